"""A port already taken is one line naming the port and the flag that changes it, exit 2:
the view's gRPC server (--serve, --port), the web viewer (--serve-web, --web-viewer-port)
and a MAVLink link listening on UDP (its connection string)."""

import os
import socket
import subprocess
import sys

import pytest

ENV = dict(os.environ, PYTHONWARNINGS="ignore")


def run(*args, cwd):
    return subprocess.run([sys.executable, "-m", "redimu_gcs", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, env=ENV, timeout=120)


def taken(kind=socket.SOCK_STREAM, host="127.0.0.1"):
    s = socket.socket(socket.AF_INET, kind)
    s.bind((host, 0))
    if kind == socket.SOCK_STREAM:
        s.listen()
    return s, s.getsockname()[1]


def one_line_error(p, *words):
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stderr and "RuntimeError" not in p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("redimu-gcs: error:"), p.stderr
    for word in words:
        assert str(word) in lines[0], lines[0]
    return lines[0]


def free_udp_link():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"mavlink:udpin:127.0.0.1:{s.getsockname()[1]}"


@pytest.mark.parametrize("host", ["127.0.0.1", "0.0.0.0"])  # a native viewer takes 0.0.0.0
def test_a_second_serve_on_a_busy_port_names_the_port_and_the_flag(tmp_path, host):
    sock, port = taken(host=host)
    with sock:
        p = run("live", "--link", free_udp_link(), "--out", tmp_path / "rec", "--duration", 1,
                "--serve", "--port", port, cwd=tmp_path)
    one_line_error(p, port, "--port", "--serve")
    assert not list((tmp_path / "rec").glob("*.rrd"))


def test_the_web_viewer_on_a_busy_port_names_the_port_and_the_flag(tmp_path):
    sock, port = taken()
    free, grpc = taken()
    free.close()
    with sock:
        p = run("live", "--link", free_udp_link(), "--out", tmp_path / "rec", "--duration", 1,
                "--serve-web", "--port", grpc, "--web-viewer-port", port, cwd=tmp_path)
    one_line_error(p, port, "--web-viewer-port")


def test_a_udp_link_on_a_bound_port_names_the_port_and_the_connection_string(tmp_path):
    sock, port = taken(socket.SOCK_DGRAM)
    with sock:
        p = run("live", "--link", f"mavlink:udpin:127.0.0.1:{port}", "--out",
                tmp_path / "rec", "--duration", 1, cwd=tmp_path)
    line = one_line_error(p, port, "already in use", "connection string")
    assert f"udpin:127.0.0.1:{port}" in line
