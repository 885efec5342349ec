"""Rerun's usual command-line flags and default addresses, without importing rerun (the
CLI builds its parser on every start, and rerun's import is slow).

Rerun's servers (--serve's gRPC server, --serve-web's web viewer) have no authentication:
anyone who can reach the port sees the view. They listen on 127.0.0.1 only (docs/signing.md,
"Servers")."""

import errno
import socket

from redimu_gcs.records.batch import InputError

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
                        help=f"host a gRPC server on {LOOPBACK} (port: --port) for viewers")
    parser.add_argument("--serve-web", action="store_true",
                        help="also serve the web viewer on 127.0.0.1 (port: --web-viewer-port; "
                             "prints the page to open)")
    parser.add_argument("--port", type=int, default=DEFAULT_GRPC_PORT, metavar="PORT",
                        help=f"the gRPC server's port (default {DEFAULT_GRPC_PORT})")
    parser.add_argument("--web-viewer-port", type=int, default=DEFAULT_WEB_PORT,
                        metavar="PORT",
                        help=f"the web viewer's port (default {DEFAULT_WEB_PORT})")
    if save:
        parser.add_argument("--save", metavar="FILE.rrd", default=None,
                            help="write an .rrd file")
    parser.add_argument("--headless", action="store_true", help="never start a viewer")


def check_listen_port(host: str, port: int, server: str, flag: str) -> None:
    """InputError, one line naming the port and `flag` (the option that changes it), when
    a server cannot listen on host:port: out of range, or taken by another listener (a
    second run, or a viewer: the native viewer listens on 0.0.0.0:9876)."""
    if not 1 <= port <= 65535:
        raise InputError(f"{flag}: expected a port from 1 to 65535, got {port}")
    with socket.socket() as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the servers bind
        try:
            probe.bind((host, port))
        except OSError as exc:
            why = ("already in use" if exc.errno == errno.EADDRINUSE
                   else exc.strerror or str(exc))
            raise InputError(f"{server}: port {port} on {host} is {why}: choose another "
                             f"with {flag} PORT") from None
