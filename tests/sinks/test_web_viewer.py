"""The web viewer, served by the tool with a live stream, opened in headless Chromium.

A simulated flight goes over real loopback links through the live pipeline into the tool's
stream, which serves gRPC and the web viewer on 127.0.0.1 (free ports). Debian's chromium,
driven by playwright and drawing with its software rasterizer, opens the page the tool
gives before the flight starts. The test waits until the viewer draws every estimator's
attitude series in the estimator's own colour (m1 and m3 aside: m1f and m3f cover them;
the estimators are the vehicle's entities /attitude/<name> and /world/vehicle/<name>):
while the flight streams (LIVE_S) and, if the starved viewer fell behind, after it (up
to WAIT_S). It checks the screenshot is neither blank nor the loading page, and keeps it
(tmp_path, and $REDIMU_ARTIFACTS when set).
"""

import functools
import http.server
import os
import shutil
import socketserver
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.drivers.sim.link_emitter import LinkEmitter, LinkPlan, free_udp_port
from redimu_gcs.drivers.source import open_source
from redimu_gcs.pipeline.configuration import load_config
from redimu_gcs.pipeline.stream_estimator import LiveEstimator
from redimu_gcs.pipeline.threads import Pipeline
from redimu_gcs.sinks import instrument
from redimu_gcs.sinks import rerun_layout as layout
from redimu_gcs.sinks.pipeline_sinks import RerunViewSink
from redimu_gcs.sinks.rerun_live import RerunLiveSink
from redimu_gcs.sinks.rerun_sink import open_recording_stream
from redimu_gcs.sinks.rerun_viewers import free_tcp_port, rerun_binary, viewer_lines
from redimu_gcs.sinks.sink import ThreadedSink
from tests.sinks.test_rerun_sink import _listening

CHROMIUM = "/usr/bin/chromium"
# FACTS.md: what makes the web viewer draw in headless Chromium here (no GPU).
CHROMIUM_ARGS = ["--no-sandbox", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update",
                 "--disable-sync", "--enable-unsafe-swiftshader", "--use-angle=swiftshader"]
VIEWPORT = {"width": 800, "height": 900}  # tall: every legend entry fits
LIVE_S = 60.0  # the flight streams this long while the test polls
WAIT_S = 150.0
SHOT_TIMEOUT_MS = 15_000
CONFIG = load_config()


def _browser_parts():
    """playwright's sync API and the chromium binary, or a failure saying what is missing
    (.ci/run installs both)."""
    missing = []
    try:
        from playwright.sync_api import TimeoutError as PlaywrightTimeout
        from playwright.sync_api import sync_playwright
    except ImportError:
        sync_playwright = PlaywrightTimeout = None
        missing.append("the playwright package (.venv/bin/pip install -e '.[test]')")
    if not os.access(CHROMIUM, os.X_OK):
        missing.append(f"Debian's chromium at {CHROMIUM} (apt-get install -y chromium)")
    if missing:
        pytest.fail("the web viewer test needs " + " and ".join(missing), pytrace=False)
    return sync_playwright, PlaywrightTimeout


def _pixels(path):
    from PIL import Image

    with Image.open(path) as im:
        return np.asarray(im.convert("RGB"))


def _colour_counts(img, colours, tol=14):
    """Pixels within `tol` (per channel) of each colour."""
    flat = img.reshape(-1, 3).astype(np.int16)
    return {name: int(np.all(np.abs(flat - np.array(rgb)) <= tol, axis=1).sum())
            for name, rgb in colours.items()}


def _distinct(img):
    flat = img.reshape(-1, 3).astype(np.int32)
    codes = (flat[:, 0] << 16) | (flat[:, 1] << 8) | flat[:, 2]
    _, counts = np.unique(codes, return_counts=True)
    return len(counts), counts.max() / len(codes)


def _keep(shot):
    """A copy of the screenshot in $REDIMU_ARTIFACTS, when set."""
    artifacts = os.environ.get("REDIMU_ARTIFACTS")
    if artifacts and shot.exists():
        Path(artifacts).mkdir(parents=True, exist_ok=True)
        shutil.copy(shot, Path(artifacts) / shot.name)
        print(f"screenshot kept: {Path(artifacts) / shot.name}")


@pytest.fixture
def rerun_home(tmp_path, monkeypatch):
    """Rerun (and the viewer's child process) write their settings under tmp_path."""
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "config"))
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "data"))


@pytest.mark.realtime
def test_web_viewer_shows_the_live_vehicle_in_headless_chromium(tmp_path, rerun_home):
    """Real time matters: the viewer draws a live stream at the links' real rate, and
    the test waits (wall clock) for it to draw; a faster flight would starve it more."""
    sync_playwright, PlaywrightTimeout = _browser_parts()
    grpc_port, web_port = free_tcp_port(), free_tcp_port()
    stream = open_recording_stream("redimu-gcs", save=tmp_path / "web.rrd", serve=True,
                                   serve_web=True, grpc_port=grpc_port, web_port=web_port)
    web = stream.web_viewer
    assert _listening(web_port) == ["0100007F"] and _listening(grpc_port) == ["0100007F"]
    assert web.url.startswith(f"http://127.0.0.1:{web_port}/?url=")
    assert f"  web viewer: open {web.url}" in viewer_lines(stream)  # what the demo prints

    flight = simulate_flight(seed=5, duration_s=150.0)
    port = free_udp_port()
    plan = LinkPlan(can_channel="web-viewer-test", mavlink_target=f"udpout:127.0.0.1:{port}")
    estimator = LiveEstimator(CONFIG, 4, gps_domain="mavlink:1")
    names = [s.name for s in estimator.specs]
    view = ThreadedSink(RerunViewSink(RerunLiveSink(stream, CONFIG.primary, 4)), decimate=True)
    pipe = Pipeline(estimator, sinks=[view])
    # m1 and m3 lie under m1f and m3f, drawn after them, while nothing is isolated
    colours = {n: layout.estimator_color(names, n) for n in names if n not in ("m1", "m3")}
    shot, loading = tmp_path / "web-viewer.png", tmp_path / "loading.png"
    found, seen = None, []

    def poll(page, t0, until_s, phase):
        """Screenshots every 3 s until every estimator is drawn or `until_s` (from t0)."""
        while (left := until_s - (time.monotonic() - t0)) > 3.0:
            page.wait_for_timeout(3000)
            try:  # a busy software rasterizer can miss a frame: poll again
                page.screenshot(path=shot, timeout=min(SHOT_TIMEOUT_MS, 1000 * (left - 3.0)))
            except PlaywrightTimeout:
                seen.append((round(time.monotonic() - t0, 1), phase, "no frame"))
                continue
            img = _pixels(shot)
            counts = {n: _tinted(img, rgb) for n, rgb in colours.items()}  # lines blend
            seen.append((round(time.monotonic() - t0, 1), phase, pipe.health.epochs,
                         min(counts.values())))
            if min(counts.values()) >= 40:
                return counts
        return None

    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS,
                                         headless=True)
            try:
                # The page loads (wasm, ~20 s under a software rasterizer) before the flight
                # starts, so the viewer is connected and waiting when the stream goes live.
                page = browser.new_page(viewport=VIEWPORT)
                page.goto(web.url)
                page.screenshot(path=loading, timeout=WAIT_S * 1000)
                t0 = time.monotonic()
                with LinkEmitter(flight, plan, speed=1.0) as emitter:
                    pipe.add_source(open_source("can:virtual:web-viewer-test", pipe.ingest,
                                                {"node_map": plan.node_map(), "gnss_node": 20}))
                    pipe.add_source(open_source(f"serial:{emitter.serial_path}", pipe.ingest,
                                                {"domain": "serial:imu3"}))
                    pipe.add_source(open_source(f"mavlink:udpin:127.0.0.1:{port}", pipe.ingest))
                    pipe.start()
                    emitter.start()
                    found = poll(page, t0, LIVE_S, "live")
                pipe.stop(5.0)
                stream.flush()
                # Two loaded cores share the emitter, the pipeline and the rasterizer: a
                # viewer that fell behind the live stream gets the time to catch up.
                found = found or poll(page, t0, WAIT_S, "after")
            finally:
                browser.close()
    finally:
        pipe.stop(5.0)
        stream.flush()
        stream.disconnect()
        web.close()
    _keep(shot)
    print(f"web viewer screenshot: {shot} (polls: time s, phase, epochs, fewest pixels {seen})")
    assert found is not None, (f"the viewer did not draw every estimator within {WAIT_S:g} s "
                               f"(time s, phase, epochs, fewest estimator pixels: {seen}); "
                               f"last screenshot {shot}")
    img, before = _pixels(shot), _pixels(loading)
    distinct, dominant = _distinct(img)
    # not blank: seen here, the drawn view has ~3000 colours and its commonest covers 84%;
    # the loading page ~300 and 95%, the viewer with no data yet ~950 and 97%
    assert distinct > 1500 and dominant < 0.92, (distinct, dominant)
    changed = np.any(img != before, axis=2).mean()
    assert changed > 0.2, changed  # not the loading page
    assert pipe.health.epochs > 0 and pipe.health.dropped_records == 0


# The demo's recording opened from a file: pane rectangles as fractions of the viewport
# (left, top, right, bottom), from the default blueprint's shares at VIEWPORT_WIDE.
VIEWPORT_WIDE = {"width": 1600, "height": 1000}
PANES = {"instrument": (0.01, 0.07, 0.32, 0.36), "3d": (0.01, 0.41, 0.32, 0.70),
         "health": (0.01, 0.75, 0.79, 0.84), "roll": (0.35, 0.07, 0.66, 0.25),
         "pitch": (0.35, 0.30, 0.66, 0.47), "yaw": (0.35, 0.52, 0.66, 0.70),
         "fault statistic": (0.68, 0.07, 0.99, 0.25), "gps nis": (0.68, 0.30, 0.99, 0.47),
         "reasons": (0.68, 0.53, 0.99, 0.70)}
OPEN_S = 150.0
"""The recording must be drawn within this long of the page's first request, with the
whole suite running beside it (then 50-90 s were seen). On a quiet machine every pane was
drawn by the second screenshot, 16.1 and 16.3 s after the request (the first, at 4.9 s,
showed the loading page; a screenshot takes some 10 s under the software rasterizer):
docs/results.md."""


class _Cors(http.server.SimpleHTTPRequestHandler):
    """Serves the recording to the web viewer, a page of another origin."""

    def end_headers(self):
        self.send_header("Access-Control-Allow-Origin", "*")
        super().end_headers()

    def log_message(self, *args):
        pass


def _crop(img, pane):
    h, w = img.shape[:2]
    left, top, right, bottom = PANES[pane]
    return img[int(top * h):int(bottom * h), int(left * w):int(right * w)]


def _tinted(img, rgb, strength=0.4, tol=18.0):
    """Pixels drawn in `rgb` on the white background: on the segment from white to rgb
    (antialiased thin lines blend with white), at least `strength` of the way."""
    flat = img.reshape(-1, 3).astype(float)
    white, target = np.full(3, 255.0), np.asarray(rgb, dtype=float)
    d = target - white
    a = ((flat - white) @ d) / (d @ d)
    off = np.linalg.norm(flat - (white + np.clip(a, 0, 1)[:, None] * d), axis=1)
    return int(((a >= strength) & (a <= 1.1) & (off < tol)).sum())


def _shaded(img, rgb, tol=18.0):
    """Pixels of a lit surface in `rgb`: a shade of it (0.35 to 1.05 of it)."""
    flat = img.reshape(-1, 3).astype(float)
    target = np.asarray(rgb, dtype=float)
    s = (flat @ target) / (target @ target)
    off = np.linalg.norm(flat - s[:, None] * target, axis=1)
    return int(((s >= 0.35) & (s <= 1.05) & (off < tol)).sum())


def _drawn(img, names):
    """Per pane, what shows it holds data: pixels in its colours (for the plots, the
    fewest among the five estimators drawn most: the others lie under them)."""
    def lines(pane):
        return sorted(_tinted(_crop(img, pane), layout.estimator_color(names, n))
                      for n in names)[-5]
    return {
        "instrument": min(_colour_counts(_crop(img, "instrument"), {
            "sky": instrument.SKY, "ground": instrument.GROUND}).values()),
        "3d": _shaded(_crop(img, "3d"), layout.estimator_color(names, CONFIG.primary)),
        "health": _tinted(_crop(img, "health"), layout.FAULT_COLORS[0]),  # drawn lighter
        **{pane: lines(pane) for pane in ("roll", "pitch", "yaw")},
        "fault statistic": min(_tinted(_crop(img, "fault statistic"), c)
                               for c in (layout.SUSPECT_COLOR, layout.THRESHOLD_COLOR)),
        "gps nis": _tinted(_crop(img, "gps nis"), (150, 150, 150)),
        "reasons": _distinct(_crop(img, "reasons"))[0],
    }


ENOUGH = {"instrument": 2000, "3d": 100, "health": 2000, "roll": 60, "pitch": 60,
          "yaw": 60, "fault statistic": 100, "gps nis": 100, "reasons": 60}
"""Seen drawn (a loaded machine's screenshot): instrument 65,730, 3d 1,011, health
16,658, roll 493, pitch 239, yaw 548, fault statistic 329, gps nis 1,081, reasons 1,026
colours; on the loading page every one is 0 (reasons 1)."""


@pytest.mark.realtime
def test_the_demo_recording_opens_with_every_default_pane_drawn(demo_run, tmp_path,
                                                                 rerun_home):
    """Real time matters: how long the web viewer takes to open the recording is what a
    crew waits for. The demo's .rrd is served over HTTP on 127.0.0.1 and opened by the
    web viewer (rerun --serve-web URL) in headless Chromium; the test waits until every
    default pane is drawn: the instrument's sky and ground, the primary in 3D, the health
    rows, the estimators in the roll, pitch and yaw plots (the five drawn most: the others
    lie under them), the fault thresholds, the GPS NIS band and the reasons' text."""
    sync_playwright, PlaywrightTimeout = _browser_parts()
    out, done = demo_run
    assert done.returncode == 0, done.stderr
    rrd = out / "demo-seed0.rrd"
    rows = (out / "demo-seed0-live.csv").read_text().splitlines()[1:100]
    names = list(dict.fromkeys(row.split(",")[1] for row in rows))  # the view's order
    files = socketserver.ThreadingTCPServer(
        ("127.0.0.1", 0), functools.partial(_Cors, directory=str(out)))
    threading.Thread(target=files.serve_forever, daemon=True).start()
    url = f"http://127.0.0.1:{files.server_address[1]}/{rrd.name}"
    port = free_tcp_port()
    viewer = subprocess.Popen([rerun_binary(), "--serve-web", "--bind", "127.0.0.1",
                               "--web-viewer-port", str(port), url],
                              stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    shot, seen, drawn = tmp_path / "demo-recording.png", [], None
    try:
        deadline = time.monotonic() + 30
        while _listening(port) != ["0100007F"] and time.monotonic() < deadline:
            time.sleep(0.2)
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS,
                                         headless=True)
            try:
                page = browser.new_page(viewport=VIEWPORT_WIDE)
                t0 = time.monotonic()
                page.goto(f"http://127.0.0.1:{port}/?url={url}")
                while (left := OPEN_S - (time.monotonic() - t0)) > 3.0:
                    page.wait_for_timeout(3000)
                    try:
                        page.screenshot(path=shot, timeout=min(SHOT_TIMEOUT_MS,
                                                               1000 * (left - 3.0)))
                    except PlaywrightTimeout:
                        continue
                    got = _drawn(_pixels(shot), names)
                    seen.append((round(time.monotonic() - t0, 1),
                                 sorted(p for p, n in got.items() if n < ENOUGH[p])))
                    if all(n >= ENOUGH[p] for p, n in got.items()):
                        drawn = got
                        break
            finally:
                browser.close()
    finally:
        viewer.terminate()
        viewer.wait(10)
        files.shutdown()
    _keep(shot)
    print(f"demo recording screenshot: {shot} (time s, panes not drawn yet: {seen})")
    assert drawn is not None, (f"not every pane drawn within {OPEN_S:g} s (time s, panes "
                               f"not drawn yet: {seen}); last screenshot {shot}")
