"""The web view in a real browser: Playwright driving Debian's chromium (no browser download;
skipped with one line where /usr/bin/chromium or playwright is missing).

* a flight at --speed 2 with the page open: the vehicle moves on the page, a closed and
  reopened page catches up with the whole track, and the page's numbers are the record's
  (steps and fallbacks as summary.json, positions as control.csv at the same vehicle time);
* a fleet at --speed 2: four vehicles in the shared frame with separation pairs, each
  vehicle's numbers its own record's;
* the run browser with a token: a wrong token is refused, the right one lists the run, shows
  its report figures and replays its tlog;
* map tiles (--web-tiles, a tile server of the test's own on 127.0.0.1): a geographic
  mission's live page and its replay draw the tiles the station's projection puts there (the
  right tile under the origin, its colour on the canvas), the grid's lat/lon labels and the
  page's projection are controller.geodetic's, no referrer (the token) reaches the tile
  server; without --web-tiles the page asks nothing of any other host;
* (slow) five WebSocket readers, or five browsers, and a stuck reader on one flight: the
  flight completes within its limits and every reader and page is fed throughout (the missed
  control periods they cost are measured by benchmarks/web_watchers.py, docs/web.md).

``GCS_WEB_SCREENSHOT=docs/web.png`` saves the live page there (docs/web.png was made so).
"""

from __future__ import annotations

import bisect
import csv
import json
import math
import os
import shutil
import subprocess
import time
from pathlib import Path

import pytest
from webtools import GCS, ROOT, free_port, start_flight, start_serve, wait_up

CHROMIUM = Path("/usr/bin/chromium")
if not CHROMIUM.exists() or shutil.which("chromium") is None:
    pytest.skip(
        "no /usr/bin/chromium (apt-get install chromium; make venv does)", allow_module_level=True
    )
sync_api = pytest.importorskip("playwright.sync_api", reason="playwright not installed")

ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
MISSION = "missions/paper_obstacle.toml"
NAME = "paper_obstacle"

pytestmark = [pytest.mark.integration, pytest.mark.slow]


@pytest.fixture
def browser():
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        yield b
        b.close()


def _js(page, expr: str):
    return page.evaluate(f"() => {expr}")


def _wait_js(page, expr: str, timeout_s: float = 60.0) -> None:
    page.wait_for_function(f"() => {expr}", timeout=timeout_s * 1000)


def _control_rows(run: Path) -> tuple[list[float], list[tuple[float, float, float]]]:
    with open(run / "control.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    return (
        [float(r["t_vehicle_s"]) for r in rows],
        [(float(r["x"]), float(r["y"]), float(r["z"])) for r in rows],
    )


def test_live_page_follows_the_flight_and_matches_the_record(browser, tmp_path: Path) -> None:
    port = free_port()
    run = tmp_path / "run"
    proc = start_flight(MISSION, run, port, "--speed", "2")
    try:
        wait_up(port, proc=proc)
        page = browser.new_page(viewport={"width": 1280, "height": 860})
        asked: list[str] = []
        page.on("request", lambda r: asked.append(r.url))
        page.goto(f"http://127.0.0.1:{port}/")
        _wait_js(
            page,
            f"window.gcs.live.vehicles['{NAME}'] && "
            f"window.gcs.live.vehicles['{NAME}'].state && "
            f"window.gcs.live.vehicles['{NAME}'].state.phase === 'tracking'",
            120,
        )
        p1 = _js(page, f"window.gcs.live.vehicles['{NAME}'].state.pos")
        shown1 = page.inner_text(f"[data-vehicle='{NAME}'] [data-field='pos']")
        time.sleep(2.0)
        p2 = _js(page, f"window.gcs.live.vehicles['{NAME}'].state.pos")
        shown2 = page.inner_text(f"[data-vehicle='{NAME}'] [data-field='pos']")
        assert math.dist(p1, p2) > 0.3, "the vehicle did not move on the page"
        assert shown1 != shown2
        assert _js(page, f"window.gcs.live.vehicles['{NAME}'].state.horizon.length") > 5
        # every figure the page lists for the vehicle is shown while it tracks
        cell = lambda f: page.inner_text(f"[data-vehicle='{NAME}'] [data-field='{f}']")  # noqa: E731
        for field in (
            "link",
            "mode",
            "armed",
            "phase",
            "pos",
            "vel",
            "yaw",
            "battery",
            "solve",
            "fallbacks",
            "u_ratio",
            "steps",
            "missed_periods",
            "err",
            "t",
        ):
            assert cell(field) not in ("", "-") and "- / -" not in cell(field), field
        assert (cell("link"), cell("mode"), cell("armed"), cell("phase")) == (
            "connected",
            "OFFBOARD",
            "yes",
            "tracking",
        )
        assert len(cell("u_ratio").split()) == 4 and len(cell("vel").split()) == 3
        events = page.inner_text("#events")
        assert "OFFBOARD" in events and "armed" in events  # the last events, newest first
        curves = _js(page, f"window.gcs.live.vehicles['{NAME}'].samples.slice(-20)")
        assert all(c[4] is not None and c[5] is not None for c in curves)  # ref z, error
        here = (f"http://127.0.0.1:{port}/", f"ws://127.0.0.1:{port}/")
        assert asked and all(u.startswith(here) for u in asked), asked  # offline: nothing else
        assert _js(page, "window.gcs.drawn.top.map") is None  # no tiles asked for: none
        shot = os.environ.get("GCS_WEB_SCREENSHOT")
        page.screenshot(path=str(ROOT / shot) if shot else str(tmp_path / "web.png"))
        first_t = _js(page, f"window.gcs.live.vehicles['{NAME}'].samples[0][0]")
        n_before = _js(page, f"window.gcs.trackLen('{NAME}')")
        page.close()
        time.sleep(1.5)
        page = browser.new_page()
        page.goto(f"http://127.0.0.1:{port}/")
        _wait_js(page, f"window.gcs.trackLen('{NAME}') > {n_before}", 30)
        assert _js(page, f"window.gcs.live.vehicles['{NAME}'].samples[0][0]") == first_t
        out, err = proc.communicate(timeout=300)
        assert proc.returncode == 0, err
    finally:
        if proc.poll() is None:
            proc.kill()
    summary = json.loads((run / "summary.json").read_text())
    _wait_js(page, f"window.gcs.live.vehicles['{NAME}'].state.steps === {summary['steps']}", 10)
    st = _js(page, f"window.gcs.live.vehicles['{NAME}'].state")
    assert st["fallbacks"] == summary["fallbacks"]
    assert page.inner_text(f"[data-vehicle='{NAME}'] [data-field='steps']") == str(summary["steps"])
    ts, ps = _control_rows(run)
    samples = _js(page, f"window.gcs.live.vehicles['{NAME}'].samples")
    tracked = [s for s in samples if s[5] is not None and ts[0] <= s[0] <= ts[-1]]
    assert len(tracked) > 50
    close = 0
    for t, x, y, z, _rz, _e in tracked:
        i = min(bisect.bisect_left(ts, t), len(ts) - 1)
        j = min((i, max(i - 1, 0)), key=lambda k: abs(ts[k] - t))
        close += abs(ts[j] - t) < 0.06 and math.dist((x, y, z), ps[j]) < 0.1
    assert close >= 0.9 * len(tracked), f"{close} of {len(tracked)} page samples match control.csv"


def test_fleet_page_shows_every_vehicle_and_matches_each_record(browser, tmp_path: Path) -> None:
    """``gcs run FLEET --headless --web``: four vehicles on one page (shared frame), moving,
    with the fleet's separation pairs; at the end each vehicle's steps and fallbacks are its
    own summary.json's (whatever the fleet's result on this machine)."""
    port = free_port()
    run = tmp_path / "fleet"
    proc = start_flight("fleets/four_cross.toml", run, port, "--speed", "2")
    try:
        wait_up(port, proc=proc)
        page = browser.new_page(viewport={"width": 1280, "height": 900})
        page.goto(f"http://127.0.0.1:{port}/")
        _wait_js(page, "Object.keys(window.gcs.live.vehicles).length === 4", 120)
        _wait_js(
            page,
            "Object.values(window.gcs.live.vehicles).every(v => v.samples.some(p => p[3] > 0.3))",
            200,
        )  # each one took off
        homes = _js(page, "Object.values(window.gcs.live.vehicles).map(v => v.scene.home)")
        assert len({tuple(h) for h in homes}) == 4  # the shared frame: four homes
        pairs = _js(page, "Object.keys(window.gcs.live.separation.pairs)")
        assert len(pairs) == 6
        assert "separation (min" in page.inner_text("#separation")
        shot = os.environ.get("GCS_WEB_FLEET_SCREENSHOT")
        if shot:
            page.screenshot(path=str(ROOT / shot))
        proc.communicate(timeout=600)
    finally:
        if proc.poll() is None:
            proc.kill()
    for name in ("a", "b", "c", "d"):
        s = json.loads((run / name / "summary.json").read_text())
        _wait_js(page, f"window.gcs.live.vehicles['{name}'].state.steps === {s['steps']}", 10)
        assert _js(page, f"window.gcs.live.vehicles['{name}'].state.fallbacks") == s["fallbacks"]


@pytest.mark.cpu_paced
def test_run_browser_token_report_and_replay(browser, tmp_path: Path, lockstep_flight) -> None:
    flight = lockstep_flight(MISSION, name="flown")
    subprocess.run(
        [str(GCS), "report", str(flight.run_dir)], check=True, timeout=300, capture_output=True
    )
    port = free_port()
    proc = start_serve(tmp_path, port, "--web-token", "tok-123")
    try:
        wait_up(port, proc=proc)
        page = browser.new_page()
        for bad in ("?token=wrong", "?token=", "", "?token=tok-124"):
            resp = page.goto(f"http://127.0.0.1:{port}/{bad}")
            assert resp is not None and resp.status == 401, bad
            assert "token required" in page.inner_text("body")
        page.goto(f"http://127.0.0.1:{port}/?token=tok-123")
        page.wait_for_selector("#run-list tbody tr[data-path='flown']", timeout=20000)
        page.click("#run-list tbody tr[data-path='flown']")
        page.wait_for_selector("#run-images img", timeout=20000)
        _wait_js(page, "document.getElementById('replay-clock').textContent.length > 0", 60)
        assert "rmse_m" in page.inner_text("#run-summary")
        loaded = _js(
            page,
            "[...document.querySelectorAll('#run-images img')]"
            ".every(i => i.complete && i.naturalWidth > 0)",
        )
        assert loaded, "a report PNG did not load"
        clock = page.inner_text("#replay-clock")
        total = float(clock.split(" of ")[1].split()[0])
        assert total > 20.0  # take-off, the 20 s circle, hold and landing
        report = (flight.run_dir / "report.md").read_text()
        assert page.inner_text("#run-report").strip() == report.strip()  # the report.md made
        # the replay's numbers are the record's: its samples where control.csv has a step at
        # the same vehicle time (t0 + t) are at that step's position
        rep = _js(page, "window.gcs.replay()")
        ts, ps = _control_rows(flight.run_dir)
        close = total_in = 0
        for t, p in zip(rep["t"], rep["p"], strict=True):
            tv = rep["t0"] + t
            if not ts[0] <= tv <= ts[-1]:
                continue
            i = min(bisect.bisect_left(ts, tv), len(ts) - 1)
            j = min((i, max(i - 1, 0)), key=lambda k: abs(ts[k] - tv))
            if abs(ts[j] - tv) < 0.005:  # the same LOCAL_POSITION_NED sample
                total_in += 1
                close += math.dist(p, ps[j]) < 0.01
        assert total_in > 100 and close == total_in, f"{close} of {total_in} replay samples"
        assert clock.endswith(f"z {rep['p'][-1][2]:.2f} m")  # the slider at the end
    finally:
        proc.terminate()
        proc.wait(timeout=20)


def _fly_watched(tmp_path: Path, watch) -> dict:
    """Fly the mission at GCS_WEB_SPEED (default 2) with ``watch(port)`` (returns a closer)
    and one WebSocket that never reads; the flight's summary.json (exit 0 asserted)."""
    port = free_port()
    run = tmp_path / "run"
    proc = start_flight(MISSION, run, port, "--speed", os.environ.get("GCS_WEB_SPEED", "2"))
    closers = []
    try:
        wait_up(port, proc=proc)
        closers.append(watch(port))
        closers.append(_stuck_reader(port).close)
        out, err = proc.communicate(timeout=600)
        assert proc.returncode == 0, err
    finally:
        if proc.poll() is None:
            proc.kill()
        for c in closers:
            c()
    return json.loads((run / "summary.json").read_text())


def test_five_readers_and_a_stuck_one_are_each_served(tmp_path: Path) -> None:
    """Five WebSocket readers taking every frame and one stuck reader on one flight: the
    flight completes within its limits and each reader is fed throughout (the stuck one
    holds up no one). What they cost the loop is measured, not asserted here:
    benchmarks/web_watchers.py, docs/web.md."""
    import threading

    from websockets.sync.client import connect

    def watch(port: int):
        stop = threading.Event()
        got = [0] * 5
        last = [-1] * 5

        def read(i: int) -> None:
            with connect(f"ws://127.0.0.1:{port}/ws", max_size=None) as ws:
                while not stop.is_set():
                    try:
                        last[i] = json.loads(ws.recv(timeout=1.0))["seq"]
                        got[i] += 1
                    except TimeoutError:
                        continue
                    except Exception:
                        return

        threads = [threading.Thread(target=read, args=(i,), daemon=True) for i in range(5)]
        for t in threads:
            t.start()

        def close() -> None:
            stop.set()
            for t in threads:
                t.join(timeout=5)
            # each was fed throughout and ended on the flight's last frame (serving() waits
            # until every connected page has been sent it)
            assert min(got) > 1, f"a reader got only {min(got)} frames: {got}"
            assert len(set(last)) == 1, f"the readers ended on different frames: {last}"

        return close

    s = _fly_watched(tmp_path, watch)
    print(f"\nfive readers: missed_periods {s['missed_periods']} of {s['steps']} steps")


def test_five_browsers_on_one_flight(tmp_path: Path) -> None:
    """Five chromium processes with the page open and a stuck reader, on the station's own
    cores: the flight completes within its limits and every page follows it to its last
    frame (its live frames counted). The missed periods are printed;
    benchmarks/web_watchers.py measures them (docs/web.md)."""
    with sync_api.sync_playwright() as p:

        def watch(port: int):
            browsers, pages = [], []
            for _ in range(5):
                b = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
                browsers.append(b)
                pages.append(b.new_page())
                pages[-1].goto(f"http://127.0.0.1:{port}/")

            def close() -> None:
                got = [page.evaluate("() => [window.gcs.live.frames, window.gcs.live.seq]")
                       for page in pages]
                for b in browsers:
                    b.close()
                frames, seqs = [g[0] for g in got], [g[1] for g in got]
                # every page was fed (a page opened late on a busy machine gets fewer frames)
                # and ended on the flight's last frame: serving() waits until each connected
                # page has been sent it
                assert min(frames) > 0, f"a page got no frames: {frames}"
                assert len(set(seqs)) == 1, f"the pages ended on different frames: {seqs}"
                print(f"\nfive browsers: frames {frames}, last frame {seqs[0]}")

            return close

        s = _fly_watched(tmp_path, watch)
    print(
        f"\nfive browsers: missed_periods {s['missed_periods']} of {s['steps']} steps, "
        f"missed_deadlines {s.get('missed_deadlines')}"
    )


def _stuck_reader(port: int):
    """A WebSocket that completes the handshake and then never reads."""
    import base64
    import socket

    s = socket.create_connection(("127.0.0.1", port), timeout=5)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    key = base64.b64encode(os.urandom(16)).decode()
    s.sendall(
        (
            f"GET /ws HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
            f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
        ).encode()
    )
    return s


def _slippy(lat: float, lon: float, z: int) -> tuple[int, int]:
    """The tile (x, y) holding lat/lon at zoom z (the OpenStreetMap formula)."""
    n = 2**z
    la = math.radians(lat)
    return (
        int((lon + 180.0) / 360.0 * n),
        int((1.0 - math.log(math.tan(la) + 1.0 / math.cos(la)) / math.pi) / 2.0 * n),
    )


def _tile_corner(x: int, y: int, z: int) -> tuple[float, float]:
    """(lat, lon) of tile (x, y)'s north-west corner at zoom z."""
    n = 2**z
    return math.degrees(math.atan(math.sinh(math.pi * (1 - 2 * y / n)))), x / n * 360.0 - 180.0


# The origin about 1 m south-east of a corner shared by four tiles at every zoom from 15 to 19
# (their indices at 19 are multiples of 16): the page must draw each of the four in its place.
_TX, _TY = (v // 16 * 16 for v in _slippy(47.397742, 8.545594, 19))
_CORNER = _tile_corner(_TX, _TY, 19)
GEO_ORIGIN = {
    "lat": round(_CORNER[0] - 1e-5, 7),
    "lon": round(_CORNER[1] + 1.5e-5, 7),
    "alt": 488.0,
}
GEO_MISSION = f"""name = "geo_circle"
[origin]
lat = {GEO_ORIGIN["lat"]}
lon = {GEO_ORIGIN["lon"]}
alt = 488.0
[vehicle]
tau = [0.5, 0.5, 0.333, 0.2]
u_max = 1.0
takeoff_altitude = 1.5
[trajectory]
type = "circle"
center = [-2.0, 0.0, 1.5]
radius = 2.0
period = 20.0
[plan]
duration = 8.0
hold_s = 1.0
"""


class TileServer:
    """Slippy-map tiles on 127.0.0.1: /{z}/{x}/{y}.png, 256 px, solid red when x + y is even,
    solid green when odd; every request's path and Referer kept."""

    def __init__(self) -> None:
        import http.server
        import io
        import threading

        from PIL import Image

        pngs = {}
        for name, rgb in (("red", (255, 0, 0)), ("green", (0, 255, 0))):
            buf = io.BytesIO()
            Image.new("RGB", (256, 256), rgb).save(buf, "PNG")
            pngs[name] = buf.getvalue()
        self.requests: list[tuple[str, str | None]] = []
        outer = self

        class Handler(http.server.BaseHTTPRequestHandler):
            def do_GET(self) -> None:  # noqa: N802 - http.server's name
                outer.requests.append((self.path, self.headers.get("Referer")))
                try:
                    z, x, y = (int(v) for v in self.path.removesuffix(".png").split("/")[1:])
                except ValueError:
                    self.send_error(404)
                    return
                body = pngs["red" if (x + y) % 2 == 0 else "green"]
                self.send_response(200)
                self.send_header("Content-Type", "image/png")
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body)

            def log_message(self, *args) -> None:
                pass

        self.httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.port = self.httpd.server_address[1]
        self.url = f"http://127.0.0.1:{self.port}/{{z}}/{{x}}/{{y}}.png"
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()


@pytest.fixture
def tiles():
    server = TileServer()
    yield server
    server.close()


def _check_map(page, canvas: str, which: str, tiles: TileServer, origin: dict) -> None:
    """The map under ``canvas`` (drawn.<which>): every tile drawn was fetched from the tile
    server, the tile holding the origin is drawn where the origin is, in its colour."""
    import io

    from PIL import Image

    _wait_js(
        page,
        f"window.gcs.drawn.{which} && window.gcs.drawn.{which}.map && "
        f"window.gcs.drawn.{which}.map.tiles.length > 0",
        60,
    )
    m = _js(page, f"window.gcs.drawn.{which}.map")
    z = m["zoom"]
    assert 15 <= z <= 19  # tens of metres on a few hundred px: street level, or the finest
    fetched = {p for p, _ in tiles.requests}
    deadline = time.monotonic() + 20
    want = {t["url"].split(str(tiles.port), 1)[1] for t in m["tiles"]}
    while time.monotonic() < deadline and not want <= fetched:
        time.sleep(0.2)
        fetched = {p for p, _ in tiles.requests}
    assert want <= fetched, want - fetched
    assert all(ref is None for _, ref in tiles.requests), "the page's URL reached the tiles"
    tx, ty = _slippy(origin["lat"], origin["lon"], z)
    (home,) = [t for t in m["tiles"] if (t["x"], t["y"]) == (tx, ty)]
    ox, oy = _js(page, f"window.gcs.drawn.{which}.frame.px(0, 0)")
    x0, y0, x1, y1 = home["rect"]
    assert x0 <= ox <= x1 and y0 <= oy <= y1, (home, ox, oy)
    # every tile's colour where it is on the canvas (dimmed, under the flight's lines)
    page.evaluate("() => new Promise(r => requestAnimationFrame(() => r()))")
    time.sleep(0.5)  # a redraw with every tile loaded
    shot = Image.open(io.BytesIO(page.locator(canvas).screenshot())).convert("RGB")
    w, h = shot.size
    checked = 0
    for t in m["tiles"]:
        x0, y0, x1, y1 = t["rect"]
        cx0, cy0, cx1, cy1 = max(x0, 0), max(y0, 0), min(x1, w - 1), min(y1, h - 1)
        if cx1 - cx0 < 30 or cy1 - cy0 < 30:
            continue  # hardly on the canvas
        red = (t["x"] + t["y"]) % 2 == 0
        votes = []
        for fx in (0.1, 0.3, 0.5, 0.7, 0.9):
            for fy in (0.1, 0.3, 0.5, 0.7, 0.9):
                px, py = int(cx0 + fx * (cx1 - cx0)), int(cy0 + fy * (cy1 - cy0))
                r, g, _b = shot.getpixel((px, py))
                votes.append((r > g + 60) if red else (g > r + 60))
        assert sum(votes) >= 0.8 * len(votes), f"tile {t}: {sum(votes)} of {len(votes)} pixels"
        checked += 1
    assert checked >= 4, f"{checked} tiles on the canvas: the origin is by a four-tile corner"


def test_map_tiles_under_a_geographic_mission(browser, tmp_path: Path, tiles) -> None:
    """--web-tiles on a geographic mission: live page and replay (gcs serve) draw the user's
    tiles where the station's projection puts them; grid labels and the page's projection
    are controller.geodetic's."""
    from controller.geodetic import GeoPoint, enu_to_geo

    mission = tmp_path / "geo_circle.toml"
    mission.write_text(GEO_MISSION)
    origin = GEO_ORIGIN
    o = GeoPoint(**origin)
    port = free_port()
    run = tmp_path / "runs" / "geo"
    proc = start_flight(str(mission), run, port, "--speed", "2", "--web-tiles", tiles.url)
    try:
        wait_up(port, proc=proc)
        page = browser.new_page(viewport={"width": 1280, "height": 860})
        page.goto(f"http://127.0.0.1:{port}/")
        _wait_js(
            page,
            "window.gcs.live.vehicles['geo_circle'] && "
            "window.gcs.live.vehicles['geo_circle'].state",
            120,
        )
        _check_map(page, "#top", "top", tiles, origin)
        shot = os.environ.get("GCS_WEB_TILES_SCREENSHOT")
        if shot:
            page.screenshot(path=str(ROOT / shot))
        # the page's projection is the station's (PX4's azimuthal equidistant)
        for east, north in ((0.0, 0.0), (25.0, -40.0), (-900.0, 1500.0), (3000.0, 2500.0)):
            lat, lon, _ = enu_to_geo(o, [east, north, 0.0])
            e2, n2 = _js(page, f"GcsDraw.Geo.project({json.dumps(origin)}, {lat}, {lon})")
            assert math.dist((e2, n2), (east, north)) < 1e-3
            la2, lo2 = _js(page, f"GcsDraw.Geo.reproject({json.dumps(origin)}, {east}, {north})")
            assert abs(la2 - lat) < 1e-9 and abs(lo2 - lon) < 1e-9
        labels = _js(page, "window.gcs.drawn.top.labels")
        for label in labels["y"]:  # "Y m LAT°" on x = 0
            y_m, lat_s = label.split(" m ")
            assert float(lat_s.rstrip("°")) == pytest.approx(
                float(enu_to_geo(o, [0.0, float(y_m), 0.0])[0]), abs=2e-6
            )
        for label in labels["x"]:  # "X m LON°" on y = 0
            x_m, lon_s = label.split(" m ")
            assert float(lon_s.rstrip("°")) == pytest.approx(
                float(enu_to_geo(o, [float(x_m), 0.0, 0.0])[1]), abs=2e-6
            )
        out, err = proc.communicate(timeout=300)
        assert proc.returncode == 0, err
    finally:
        if proc.poll() is None:
            proc.kill()
    tiles.requests.clear()
    sport = free_port()
    serve = start_serve(tmp_path / "runs", sport, "--web-tiles", tiles.url)
    try:
        wait_up(sport, proc=serve)
        page = browser.new_page()
        page.goto(f"http://127.0.0.1:{sport}/")
        page.wait_for_selector("#run-list tbody tr[data-path='geo']", timeout=20000)
        page.click("#run-list tbody tr[data-path='geo']")
        _check_map(page, "#replay", "replay", tiles, origin)
    finally:
        serve.terminate()
        serve.wait(timeout=20)
