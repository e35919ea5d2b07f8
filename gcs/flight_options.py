"""The options `gcs fly` and `gcs run` share, declared once with one set of limits:
``--connect``, ``--speed``, ``--signing-key`` and ``--mock-option`` (command-line side only;
each call returns a fresh typer option for one command's signature)."""

from __future__ import annotations

from typing import Any

import typer

#: --speed range the station accepts: the bundled mock's own (sitl-mock --speed, 0.01..1000),
#: or with --connect the vehicle's speed factor (SITL lockstep).
SPEED_MIN, SPEED_MAX = 0.01, 1000.0


def connect_option() -> Any:
    return typer.Option(
        None,
        "--connect",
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
    return typer.Option(
        None, "--signing-key", help="MAVLink 2 signing passphrase file (one line)."
    )


def mock_option_option() -> Any:
    return typer.Option(
        [],
        "--mock-option",
        metavar="KEY=VALUE",
        help="Bundled mock only: KEY=VALUE sitl-mock option, e.g. autopilot=ardupilot, "
        "prearm_s=2, plant=px4, wind=1,0,0, loss=0.2, latency_ms=50, mismatch=0.2 "
        "(repeatable).",
    )
