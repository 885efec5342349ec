"""Viewers of a live stream: the web viewer on loopback, and a gRPC viewer that may come and go.

- `WebViewer`: rerun-sdk 0.41's `serve_web_viewer` has no bind address (it listens on
  0.0.0.0). The `rerun` CLI given a gRPC URL, `rerun --serve-web --bind 127.0.0.1
  --web-viewer-port W URL`, hosts only the web viewer's files (no gRPC server of its own),
  on 127.0.0.1; this runs it as a child process and knows the page to open.
- `ViewerStream`: rerun-sdk 0.41's GrpcSink does not reconnect. Once its viewer is gone
  the sink reports "gRPC connection severed" and drops everything logged after, and a sink
  made while no viewer listens gives up after about 6 s; a new sink on the same
  RecordingStream would replace (and truncate) its .rrd. So the viewer gets a
  RecordingStream of its own (same application and recording id) and every call goes to
  both; a watcher thread checks the viewer every `check_s` (a flush with a short timeout),
  counts a disconnect when it is gone, connects a fresh GrpcSink every `retry_s` until it
  answers, and then sends the static entities and the blueprint again (a new viewer has
  none of them). The .rrd and served streams never wait on the viewer.
"""

from __future__ import annotations

import atexit
import os
import socket
import subprocess
import tempfile
import threading
import time
import urllib.parse
import uuid

import rerun as rr

LOOPBACK = "127.0.0.1"
BACK_S = 5.0
"""For this long after the viewer answers again, ViewerStream.state says "back"."""


def free_tcp_port(host: str = LOOPBACK) -> int:
    """A TCP port free on `host` now (the OS's choice)."""
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def rerun_binary() -> str:
    """The `rerun` executable of the installed rerun-sdk: the binary itself, not the venv's
    Python wrapper (which runs it as a child that outlives a plain terminate)."""
    import rerun_cli  # lazy: only when a viewer process is started

    return os.path.join(os.path.dirname(rerun_cli.__file__), "rerun")


def web_viewer_url(grpc: str, host: str, port: int) -> str:
    """The page that opens the web viewer at host:port on the gRPC server `grpc`."""
    return f"http://{host}:{port}/?url={urllib.parse.quote(grpc, safe='')}"


def _end_with_parent() -> None:
    """In the child, before exec: SIGTERM when the parent dies, even by SIGKILL (Linux;
    the parent is the forking thread, hence only from the main thread)."""
    try:
        import ctypes  # lazy: only where a child is started, and Linux's prctl may be missing

        ctypes.CDLL(None, use_errno=True).prctl(1, 15)  # PR_SET_PDEATHSIG, SIGTERM
    except (OSError, AttributeError):
        pass


class WebViewer:
    """Rerun's web viewer, served over HTTP on host:port (127.0.0.1, a free port unless
    given) by the rerun CLI in a child process, connected to the gRPC server `connect_to`.

    `url` is the page to open. `close()` stops it; so do the interpreter's exit and, made
    from the main thread, the death of this process. Raises OSError when the server does
    not listen within `timeout_s`.
    """

    def __init__(self, connect_to: str, host: str = LOOPBACK, port: int | None = None,
                 timeout_s: float = 20.0):
        self.host, self.port = host, port or free_tcp_port(host)
        self.grpc_url = connect_to
        self.url = web_viewer_url(connect_to, host, self.port)
        self._log = tempfile.TemporaryFile()
        self._proc = subprocess.Popen(
            [rerun_binary(), "--serve-web", "--bind", host, "--web-viewer-port",
             str(self.port), connect_to],
            stdin=subprocess.DEVNULL, stdout=self._log, stderr=subprocess.STDOUT,
            preexec_fn=_end_with_parent if threading.current_thread() is threading.main_thread()
            else None)
        atexit.register(self.close)
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                with socket.create_connection((host, self.port), timeout=0.5):
                    return
            except OSError:
                pass
            if self._proc.poll() is not None or time.monotonic() > deadline:
                self._log.seek(0)
                tail = self._log.read().decode(errors="replace").strip().splitlines()[-3:]
                self.close()
                raise OSError(f"the web viewer did not start on {host}:{self.port}: "
                              + (" | ".join(tail) or "no output"))
            time.sleep(0.1)

    def close(self) -> None:
        """Stop the web viewer's server. Idempotent."""
        if self._proc.poll() is None:
            self._proc.terminate()
            try:
                self._proc.wait(5.0)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait(5.0)
        self._log.close()


class ViewerStream:
    """A RecordingStream (`main`: the .rrd, a served gRPC, or disabled) plus a viewer at
    `url` over gRPC that may go away and come back (see the module doc).

    It answers the calls the sinks make of a RecordingStream (log, send_columns,
    send_blueprint, flush, disconnect, is_enabled); each goes to `main` and to the viewer.
    `state` is "up", "lost" or "back" (answering again since the last disconnect);
    `disconnects` and `reconnects` count. While "lost", nothing but the static entities and
    the blueprint goes to the viewer (a sink still connecting to nobody makes each call
    slower). `flush()` and `disconnect()` never wait on the viewer longer than
    `flush_timeout_s`, nor fail because of it.
    """

    def __init__(self, main: rr.RecordingStream, url: str, app_id: str = "redimu-gcs",
                 recording_id: str | None = None, default_blueprint=None, *,
                 check_s: float = 1.0, retry_s: float = 2.0, flush_timeout_s: float = 0.5):
        self.main = main
        self.url = url
        self.check_s, self.retry_s, self.flush_timeout_s = check_s, retry_s, flush_timeout_s
        self.viewer = rr.RecordingStream(app_id, recording_id=recording_id or str(uuid.uuid4()))
        self.state = "up"
        self.disconnects = 0
        self.reconnects = 0
        self._default_blueprint = default_blueprint
        self._static: dict[tuple, tuple] = {}
        self._blueprint: tuple | None = None
        self._lock = threading.Lock()
        self._closed = threading.Event()
        self._last_attempt = self._back_s = time.monotonic()
        self.viewer.set_sinks(rr.GrpcSink(url), default_blueprint=default_blueprint)
        self._thread = threading.Thread(target=self._watch, name="viewer-link", daemon=True)
        self._thread.start()

    # the calls of a RecordingStream ------------------------------------------------------
    def log(self, entity_path, entity, *extra, static: bool = False, **kwargs) -> None:
        self.main.log(entity_path, entity, *extra, static=static, **kwargs)
        if static:  # kept to send again to a viewer that comes back
            with self._lock:
                self._static[(str(entity_path), type(entity).__name__)] = (entity_path, entity,
                                                                           extra, kwargs)
        if self.state != "lost":
            self.viewer.log(entity_path, entity, *extra, static=static, **kwargs)

    def send_columns(self, *args, **kwargs) -> None:
        self.main.send_columns(*args, **kwargs)
        if self.state != "lost":  # while lost, a sink that is connecting only slows callers
            self.viewer.send_columns(*args, **kwargs)

    def send_blueprint(self, blueprint, **kwargs) -> None:
        self.main.send_blueprint(blueprint, **kwargs)
        with self._lock:
            self._blueprint = (blueprint, kwargs)
        self.viewer.send_blueprint(blueprint, **kwargs)

    def is_enabled(self) -> bool:
        return True

    def get_recording_id(self) -> str | None:
        return self.viewer.get_recording_id()

    def flush(self, *, timeout_sec: float = 1e38) -> None:
        """Flush `main` (as RecordingStream.flush) and the viewer (briefly, errors ignored)."""
        self._flush_viewer()
        if self.main.is_enabled():
            self.main.flush(timeout_sec=timeout_sec)

    bounds_its_disconnect = True  # `main` bounds its own (sinks/rrd_file.py)

    def disconnect(self) -> None:
        """Close `main` first (finalizing its .rrd), then stop watching and close the
        viewer's connection (rerun-sdk gives a sink still connecting up to 5 s more)."""
        if self.main.is_enabled():
            self.main.disconnect()
        self._closed.set()
        if self._thread is not threading.current_thread():
            self._thread.join(self.retry_s + 2 * self.flush_timeout_s + 1.0)
        self._flush_viewer()
        self.viewer.disconnect()

    # the watcher -------------------------------------------------------------------------
    def _flush_viewer(self) -> str:
        """"ok", "waiting" (not flushed within the timeout: busy, or still connecting) or
        "down" (the sink gave up: the viewer is gone or never answered)."""
        try:
            self.viewer.flush(timeout_sec=self.flush_timeout_s)
            return "ok"
        except RuntimeError as exc:
            return "waiting" if "timed out" in str(exc) else "down"

    def _connect_again(self) -> None:
        self._last_attempt = time.monotonic()
        self.viewer.set_sinks(rr.GrpcSink(self.url), default_blueprint=self._default_blueprint)
        with self._lock:
            static, blueprint = list(self._static.values()), self._blueprint
        for path, entity, extra, kwargs in static:
            self.viewer.log(path, entity, *extra, static=True, **kwargs)
        if blueprint is not None:
            self.viewer.send_blueprint(blueprint[0], **blueprint[1])

    def _watch(self) -> None:
        while not self._closed.wait(self.check_s):
            probe = self._flush_viewer()
            if self.state != "lost":
                if probe == "down":
                    self.state = "lost"
                    self.disconnects += 1
                    self._connect_again()
                elif (probe == "ok" and self.state == "back"
                      and time.monotonic() - self._back_s >= BACK_S):
                    self.state = "up"
            elif probe == "ok":
                self._back_s = time.monotonic()
                self.state = "back"
                self.reconnects += 1
            elif probe == "down" and time.monotonic() - self._last_attempt >= self.retry_s:
                self._connect_again()


def viewer_lines(stream) -> list[str]:
    """What to tell the user about the viewers of a stream from `open_recording_stream`:
    the gRPC server it serves, the web viewer's page, the viewer it streams to."""
    lines = []
    served = getattr(stream, "served_url", None)
    if served:
        lines.append(f"  serving the view at {served} (open it with: rerun {served})")
    web = getattr(stream, "web_viewer", None)
    if web is not None:
        lines.append(f"  web viewer: open {web.url}")
    if isinstance(stream, ViewerStream):
        lines.append(f"  streaming the view to {stream.url} (if the viewer goes away, it is "
                     "connected again when it comes back)")
    return lines
