"""The options `gcs fly` and `gcs run` share, declared once with one set of limits:
``--connect``, ``--speed``, ``--signing-key``, ``--mock-option`` and the web view's ``--web``,
``--web-public``, ``--web-token``, ``--web-tiles`` (those last three `gcs serve` too)
(command-line side only; each call returns a fresh typer option for one command's
signature)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer

from gcs.station import SPEED_MAX, SPEED_MIN  # the limits live with the station's checks


def check_connect(url: str | None) -> str | None:
    """Typer callback for every command's ``--connect``: a given one checked
    (:func:`gcs.link.url.check_connection`), a wrong one a usage error (exit 2) before
    anything is created or started; None or "" (not given) passed through."""
    if not url:
        return url
    # lazy: gcs --help loads this module; gcs.link's package loads pymavlink
    from gcs.link.url import check_connection

    try:
        return check_connection(url)
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from None


def connect_option() -> Any:
    return typer.Option(
        None,
        "--connect",
        callback=check_connect,
        help="Vehicle URL (pymavlink: udpin:/udpout:/tcp:/serial), e.g. udpin:127.0.0.1:14540 "
        "(PX4 SITL). Default: start the bundled sitl-mock and connect to it.",
    )


def speed_option() -> Any:
    return typer.Option(
        1.0,
        "--speed",
        min=SPEED_MIN,
        max=SPEED_MAX,
        help="Vehicle time / wall time: the bundled mock runs K times faster than real time; "
        "with --connect, the vehicle's own speed factor (SITL lockstep).",
    )


def signing_key_option() -> Any:
    return typer.Option(None, "--signing-key", help="MAVLink 2 signing passphrase file (one line).")


def mock_option_option() -> Any:
    return typer.Option(
        [],
        "--mock-option",
        metavar="KEY=VALUE",
        help="Bundled mock only: KEY=VALUE sitl-mock option, e.g. autopilot=ardupilot, "
        "prearm_s=2, plant=px4, wind=1,0,0, loss=0.2, latency_ms=50, mismatch=0.2 "
        "(repeatable).",
    )


def web_option() -> Any:
    return typer.Option(
        None,
        "--web",
        metavar="[HOST:]PORT",
        help="A read-only live web view of the flight at HOST:PORT (default host 127.0.0.1; "
        "docs/web.md).",
    )


def web_public_option() -> Any:
    return typer.Option(
        False,
        "--web-public",
        help="Allow --web on a non-loopback address; the page then needs the token.",
    )


def web_token_option() -> Any:
    return typer.Option(
        None,
        "--web-token",
        envvar="GCS_WEB_TOKEN",
        help="Token the web page must present (generated with --web-public if not given).",
    )


def web_tiles_option() -> Any:
    return typer.Option(
        None,
        "--web-tiles",
        metavar="URL",
        help="Map tiles under a geographic mission's grid on the web page, fetched by the "
        "browser from this template, e.g. http://127.0.0.1:8080/{z}/{x}/{y}.png "
        "(default: none, the page needs no network).",
    )


def web_flags(web: str | None, public: bool, token: str | None, tiles: str | None) -> Any:
    """The web view's four flags as one :class:`gcs.web.flags.WebFlags` (checked later, by
    the library, against the run folder)."""
    # lazy: gcs --help loads this module; gcs.web.flags (with gcs.web.server) costs ~20 ms
    from gcs.web.flags import WebFlags

    return WebFlags(web, public, token, tiles)


def web_options_or_exit(
    web: str | None, public: bool, token: str | None, tiles: str | None, runs_root: Path
) -> Any:
    """``--web``/``--web-public``/``--web-token``/``--web-tiles`` checked
    (:func:`gcs.web.live.web_from_flags`; ``runs_root``: the folder the page's run browser
    shows): the :class:`gcs.web.live.WebOptions`, or None without ``--web``. Exit 2 with one
    line on an address or tile URL it refuses, or ``--web-public``/``--web-tiles`` without
    ``--web`` (called before anything is started)."""
    if web is None and not public and not tiles:
        return None  # gcs.web (numpy) is not imported for a flight without the web view
    # lazy: gcs.web.live loads the web view (NumPy), only with --web
    from gcs.web.live import WebError, web_from_flags

    try:
        return web_from_flags(web_flags(web, public, token, tiles), runs_root)
    except WebError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
