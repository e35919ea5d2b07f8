"""`gcs soak MISSION... --duration 30m --speed 10`: missions flown back to back by one station
process against one bundled sitl-mock over one link, each into its own run directory, with the
station's and the mock's memory sampled after every flight and every record checked from its
files (:mod:`gcs.soak`). Prints one line per flight on stderr, the verdict at the end, and the
soak's directory on stdout. Exit codes: 0 every criterion held (``OUT/soak.json``'s
``passed``), 1 one did not (each failure printed), 2 a mission, option or ``--out`` refused
(nothing started or armed). SIGTERM and Ctrl-C stop the soak (the flight under way is not
landed: the bundled mock is stopped with it). This module is the command line only.
"""

from __future__ import annotations

import re
import signal
from pathlib import Path

import typer

from gcs.flight_options import mock_option_option, speed_option
from gcs.terminal import BadInput, ExitCode, echo

_UNITS = {"": 1.0, "s": 1.0, "m": 60.0, "h": 3600.0}


def parse_duration(text: str) -> float:
    """``"90"``, ``"90s"``, ``"30m"``, ``"1.5h"`` -> seconds; BadInput otherwise."""
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+)\s*([smh]?)\s*", text)
    if m is None:
        raise BadInput(f"error: --duration {text!r}: want seconds, or a number with s, m or h "
                       "(e.g. 30m)")
    return float(m.group(1)) * _UNITS[m.group(2)]


def register(app: typer.Typer) -> None:
    @app.command("soak", short_help="Fly missions back to back for a while: memory, records.")
    def soak(
        missions: list[Path] = typer.Argument(..., help="Mission files, flown in turn (one "
                                              "[vehicle] for all)."),
        duration: str | None = typer.Option(
            None, "--duration", help="Wall time after which no flight starts: 1800, 30m, 2h."),
        flights: int | None = typer.Option(None, "--flights", min=1,
                                           help="Stop after this many flights."),
        speed: float = speed_option(),
        lockstep: bool = typer.Option(
            False, "--lockstep", help="The bundled mock in lockstep (docs/lockstep.md): as fast "
            "as the CPU allows, the same flights every run. Excludes --speed."),
        out: Path | None = typer.Option(
            None, "--out", help="Soak directory (default runs/<UTC>_soak)."),
        mock_option: list[str] = mock_option_option(),
        max_rss_growth: float = typer.Option(
            0.10, "--max-rss-growth", help="Largest RSS growth after the warm-up (fraction of "
            "the RSS at its end) that passes, station and mock alike."),
        quiet: bool = typer.Option(False, "--quiet", help="No line per flight."),
    ) -> None:
        """Fly MISSIONS in turn, back to back, for --duration (wall) or --flights, in one
        station process against one bundled mock; exit 0 only when every flight completed
        within its limits with a complete record, no control period was missed, no setpoint
        exceeded u_max, nothing entered an obstacle and the RSS of station and mock stayed
        within --max-rss-growth after the warm-up (docs/soak.md)."""
        try:
            code = _soak(missions, duration, flights, speed, lockstep, out, mock_option,
                         max_rss_growth, quiet)
        except BadInput as exc:
            typer.echo(str(exc), err=True)
            raise typer.Exit(int(ExitCode.BAD_INPUT)) from None
        raise typer.Exit(int(code))


def _soak(missions: list[Path], duration: str | None, flights: int | None, speed: float,
          lockstep: bool, out: Path | None, mock_option: list[str], max_rss_growth: float,
          quiet: bool) -> ExitCode:
    # lazy: gcs --help loads this module; the soak's library (the engine, CasADi) only runs
    from gcs.bundled_mock import mock_options
    from gcs.record import default_run_dir
    from gcs.soak import FlightRow, SoakConfig, run_soak

    try:
        opts = mock_options(list(mock_option))
    except ValueError as exc:
        raise BadInput(f"error: {exc}") from None
    cfg = SoakConfig(
        missions=tuple(missions), out=out if out is not None else default_run_dir("soak"),
        duration_s=parse_duration(duration) if duration is not None else None, flights=flights,
        speed=speed, lockstep=lockstep, mock_options=opts, max_rss_growth=max_rss_growth)

    def line(r: FlightRow) -> None:
        if not quiet:
            rss = "-" if r.station_rss_kb is None else f"{r.station_rss_kb / 1024:.0f}"
            mrss = "-" if r.mock_rss_kb is None else f"{r.mock_rss_kb / 1024:.0f}"
            rec = "complete" if not r.record_problems else "INCOMPLETE: " + r.record_problems[0]
            echo(f"flight {r.n} {r.mission}: {r.result} ({r.reason}); missed {r.missed_periods}"
                 f"; {r.wall_s:.1f} s wall; record {rec}; RSS station {rss} MB, mock {mrss} MB",
                 err=True)

    old = signal.signal(signal.SIGTERM, _interrupt)
    try:
        res = run_soak(cfg, on_flight=line)
    except RuntimeError as exc:
        echo(f"error: bundled sitl-mock did not start: {exc}", err=True)
        return ExitCode.FAILED
    except KeyboardInterrupt:  # the mock is stopped; soak.json holds the flights finished
        echo(f"interrupted: {cfg.out}/soak.json holds the flights finished", err=True)
        return ExitCode.FAILED
    finally:
        signal.signal(signal.SIGTERM, old)
    st, mk = res.rss.get("station", {}), res.rss.get("mock", {})
    echo(f"{len(res.flights)} flights, {res.wall_s:.0f} s wall, {res.vehicle_s:.0f} s vehicle "
         f"time; RSS growth after warm-up: station {_pct(st.get('growth'))}, mock "
         f"{_pct(mk.get('growth'))}; load average {res.load_average}", err=True)
    for f in res.failures:
        echo(f"FAILED: {f}", err=True)
    echo("passed" if res.passed else "not passed", err=True)
    echo(cfg.out)
    return ExitCode.OK if res.passed else ExitCode.FAILED


def _interrupt(_sig: int, _frame: object) -> None:
    raise KeyboardInterrupt


def _pct(g: float | None) -> str:
    return "-" if g is None else f"{100 * g:+.1f} %"
