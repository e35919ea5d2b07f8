"""The web view around a flight: what ``--web`` on ``gcs run`` (headless or the terminal
station), ``gcs fly`` and the fleet runs wrap the flight in. :func:`web_options` checks the
address, token and tile rules before anything flies (a :class:`~gcs.web.server.WebError` is
a usage error); :func:`serving` then starts the feed and the server for the flight's
duration. A server that cannot start is reported with ``say`` and the flight goes on without
it; one that fails later ends only itself.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gcs.web.feed import LiveFeed, Sources, Vehicle
from gcs.web.flags import WebFlags
from gcs.web.server import Bind, WebError, WebServer, check_bind, check_tiles, parse_address


@dataclass(frozen=True)
class WebOptions:
    """A checked ``--web`` request: where to bind (and the token), the run folder the page's
    run browser shows (None: none) and the map-tile URL template (None: the grid only)."""

    bind: Bind
    runs_root: Path | None
    tiles: str | None = None


def web_options(
    address: str,
    *,
    public: bool = False,
    token: str | None = None,
    runs_root: Path | None = None,
    tiles: str | None = None,
) -> WebOptions:
    """``--web [HOST:]PORT`` with ``--web-public``/``--web-token`` checked
    (:func:`gcs.web.server.check_bind`) and ``--web-tiles`` (:func:`gcs.web.server.check_tiles`);
    raises WebError."""
    host, port = parse_address(address)
    return WebOptions(
        check_bind(host, port, public=public, token=token), runs_root, check_tiles(tiles)
    )


def session_sources(get_session: Callable[[], Any]) -> Sources:
    """Sources of one vehicle: the session ``get_session()`` returns once it exists, named
    after its mission, in its home frame."""

    def sources() -> dict[str, Vehicle]:
        s = get_session()
        if s is None:
            return {}
        return {s.mission.name: Vehicle(s, np.zeros(3))}

    return sources


def adapter_sources(get_adapter: Callable[[], Any]) -> Sources:
    """Sources of the terminal station's one vehicle (``gcs fly``): the
    :class:`gcs.tui.session.SessionAdapter` ``get_adapter()`` returns (None: none yet), in its
    home frame, once its session process has pushed a first snapshot. The adapter's
    ``snapshot()`` is that latest pushed copy, so the feed never calls into the process that
    runs the control loop."""

    def sources() -> dict[str, Vehicle]:
        a = get_adapter()
        if a is None or a.snapshot() is None:
            return {}
        return {a.mission.name: Vehicle(a, np.zeros(3))}

    return sources


def fleet_sources(get_flight: Callable[[], Any]) -> Sources:
    """Sources of a fleet: every session of the :class:`gcs.fleet.flight.FleetFlight`
    ``get_flight()`` returns, in the fleet's shared frame (shifted by each vehicle's home)."""

    def sources() -> dict[str, Vehicle]:
        flight = get_flight()
        if flight is None:
            return {}
        return {
            name: Vehicle(s, np.asarray(flight.fleet.vehicle(name).home, float))
            for name, s in list(flight.sessions.items())
        }

    return sources


@contextlib.contextmanager
def serving(
    opts: WebOptions,
    sources: Sources,
    *,
    title: str = "",
    separation_m: float | None = None,
    say: Callable[[str], None] = print,
) -> Iterator[WebServer | None]:
    """Feed and server running for the ``with`` block (the server, or None when it could not
    start). At the end the feed polls once more and the server stops once every connected page
    has been sent that last frame (at most SEND_TIMEOUT_S + 4 POLL_S later)."""
    # lazy: Starlette (gcs.web.app) once the server starts: --web's flags are checked
    # (web_from_flags) before anything flies, and a bad one exits 2 without it
    from gcs.web.app import POLL_S, SEND_TIMEOUT_S, build_app

    feed = LiveFeed(sources, title=title, separation_m=separation_m)
    app = build_app(feed, opts.runs_root, token=opts.bind.token, tiles=opts.tiles)
    server: WebServer | None = None
    try:
        server = WebServer(app, opts.bind)
        say(f"web view (read-only): {server.start()}")
        feed.start()
    except (WebError, OSError) as exc:
        say(f"warning: {exc}; flying without the web view")
        server = None
    try:
        yield server
    finally:
        if server is not None:
            with contextlib.suppress(Exception):
                feed.stop()
                # the last frame out to every page still connected (a page whose send times
                # out is dropped by then, so this wait is bounded)
                deadline = time.monotonic() + SEND_TIMEOUT_S + 4 * POLL_S
                while not app.state.live.caught_up(feed.seq) and time.monotonic() < deadline:
                    time.sleep(POLL_S)
            server.stop()


def web_from_flags(flags: WebFlags, runs_root: Path) -> WebOptions | None:
    """``flags`` checked (:func:`web_options`; ``runs_root``: the folder the page's run browser
    shows): the :class:`WebOptions`, or None without ``--web``. WebError on an address or tile
    URL it refuses, or ``--web-public``/``--web-tiles`` without ``--web``."""
    if not flags.wanted():
        return None
    return web_options(flags.web, public=flags.public, token=flags.token, runs_root=runs_root,
                       tiles=flags.tiles)
