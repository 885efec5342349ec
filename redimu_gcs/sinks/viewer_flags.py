"""Rerun's usual command-line flags and default addresses, without importing rerun (the
CLI builds its parser on every start, and rerun's import is slow)."""

DEFAULT_GRPC_PORT = 9876
DEFAULT_WEB_PORT = 9090
LOOPBACK = "127.0.0.1"


def grpc_url(host: str = LOOPBACK, port: int = DEFAULT_GRPC_PORT) -> str:
    """The URL a viewer connects to for a gRPC server at host:port."""
    return f"rerun+http://{host}:{port}/proxy"


def add_viewer_arguments(parser, save: bool = True) -> None:
    """--connect [URL], --serve, --serve-web, --save FILE.rrd, --headless on an argparse parser
    (save=False: without --save, for a command whose --save means something else)."""
    parser.add_argument("--connect", nargs="?", const=True, default=None, metavar="URL",
                        help="stream to a running viewer (default URL: "
                             f"{grpc_url()})")
    parser.add_argument("--serve", action="store_true",
                        help=f"host a gRPC server on {LOOPBACK}:{DEFAULT_GRPC_PORT} for viewers")
    parser.add_argument("--serve-web", action="store_true",
                        help="also serve the web viewer on 127.0.0.1 (prints the page to open)")
    if save:
        parser.add_argument("--save", metavar="FILE.rrd", default=None,
                            help="write an .rrd file")
    parser.add_argument("--headless", action="store_true", help="never start a viewer")
