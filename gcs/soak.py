"""`gcs soak`: missions flown back to back for a wall-clock duration (or a number of
flights) by one station process against one bundled sitl-mock, over one MAVLink link kept open
(:mod:`gcs.link.shared`), as a station flies mission after mission in the field.

Flight k (from 1) flies ``missions[(k - 1) % len(missions)]`` into ``OUT/NNNN_<mission>/`` (a
complete run directory, as ``gcs run --headless`` writes it); the mock's own log is
``OUT/mock/``. After every flight the station's and the mock's resident memory (RSS, kB, from
``/proc/<pid>/status``) are sampled and the flight's record is checked from its files
(:func:`gcs.record_audit.check_record`); at the end the mock's log is audited for setpoints
above u_max and samples inside an obstacle while armed (:func:`gcs.record_audit.audit_vehicle_log`).
``OUT/soak.json`` is rewritten after every flight (``"finished": false`` until the end), so a
killed soak leaves a consistent account of the flights it finished.

The soak passes (:attr:`SoakResult.passed`) when every flight completed within its limits,
every record is complete, no control period was missed (the summaries' ``missed_periods``), no
setpoint exceeded u_max, no armed sample was inside an obstacle, and each process's RSS after
the warm-up (the first :data:`WARMUP_FRACTION` of the flights, at least one round of the
missions) stayed within
``max_rss_growth`` of its value at the end of the warm-up. A flight whose preflight fails ends
the soak (``stopped``; nothing was armed, and the next flights would be refused alike). The mock
is started with ``--battery-swap`` and ``--carry-home``: at every disarm it has a full battery
(it lasts about 20 min of armed flight) and stands on home again, as an operator leaves it
between flights, so a flight that landed elsewhere (a failsafe, an abort) does not move the
next one's start.

Between two flights, and once before the first, the station's memory is settled
(:func:`settle_memory`): a full garbage collection, whose survivors are then frozen
(``gc.freeze``) until the next one, and the C library's free memory handed back to the system
(glibc's ``malloc_trim``). A flight's objects (its session, its solver with the C
workspace behind it, its record's buffers) hold one another in reference cycles, which only a
collection frees, and the interpreter's thresholds count objects, not the memory behind them:
unsettled, they would stay for tens of flights and then be freed during a later flight, in one
pause of the control loop. And each thread a flight starts (the control thread, the
watchdog) allocates in a malloc arena of its own, taken from those free at its start: under
load another one than the flight before, which keeps what it grew to, free but resident, unless
it is trimmed. The RSS is sampled after the settling; :func:`run_soak` unfreezes
at its end.

Every mission must fly the same ``[vehicle]`` (the one mock flies it); a mission refused by its
plan, an unwritable ``OUT`` or a bad mock option is :class:`gcs.terminal.BadInput` before
anything starts.
"""

from __future__ import annotations

import ctypes
import gc
import json
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gcs.bundled_mock import bundled_mock
from gcs.engine import run_mission
from gcs.geo_origin import OriginError, load_for_flight
from gcs.link.shared import SharedLink
from gcs.mission import MissionError
from gcs.plan import plan_report
from gcs.record import check_run_dir
from gcs.record_audit import audit_vehicle_log, check_record
from gcs.terminal import BadInput

#: the share of the flights that is warm-up (caches, the solver's first builds): RSS growth is
#: measured against the RSS at its end
WARMUP_FRACTION = 0.1


@dataclass(frozen=True)
class SoakConfig:
    """What to soak: ``missions`` (files, flown in turn), ``out`` (the soak's directory),
    ``duration_s`` (wall s: no flight starts after it; None: no limit), ``flights`` (stop after
    this many; None: no limit; one of the two is required), ``speed`` (vehicle time / wall
    time of the bundled mock) or ``lockstep``, ``mock_options`` (checked sitl-mock options),
    ``max_rss_growth`` (fraction)."""

    missions: tuple[Path, ...]
    out: Path
    duration_s: float | None = None
    flights: int | None = None
    speed: float = 1.0
    lockstep: bool = False
    mock_options: dict[str, Any] = field(default_factory=dict)
    max_rss_growth: float = 0.10


@dataclass(frozen=True)
class FlightRow:
    """One flight of the soak: its number, mission, run directory (relative to OUT), result
    and reason, within limits, missed control periods, tracking time (s of vehicle time, the
    summary's ``duration_s``), wall time (s, from the session's creation to the record's
    check), the record's problems (empty: complete), RSS (kB) of the station and the mock
    after it, and ``settle_ms`` (wall ms) the station's memory settling after it
    (:func:`settle_memory`) took."""

    n: int
    mission: str
    run_dir: str
    result: str
    reason: str
    within_limits: bool
    missed_periods: int
    tracking_s: float
    wall_s: float
    record_problems: list[str]
    station_rss_kb: int | None
    mock_rss_kb: int | None
    settle_ms: float = 0.0


@dataclass
class SoakResult:
    """The soak's account (``OUT/soak.json``; see the module docstring for the criteria):
    ``wall_s`` from the first flight's start to the last one's end, ``vehicle_s`` the
    vehicle's clock at the end (the mock's ``sim_time_s``), ``vehicle_audit`` the mock log's
    audit (``armed_s``: vehicle time armed), ``load_average`` (1, 5, 15 min) at the end."""

    config: dict[str, Any]
    flights: list[FlightRow] = field(default_factory=list)
    wall_s: float = 0.0
    vehicle_s: float = 0.0
    finished: bool = False
    rss: dict[str, Any] = field(default_factory=dict)
    vehicle_audit: dict[str, Any] = field(default_factory=dict)
    load_average: list[float] = field(default_factory=list)
    failures: list[str] = field(default_factory=list)
    #: why the soak stopped before its end (a flight's preflight failed), or ""
    stopped: str = ""

    @property
    def passed(self) -> bool:
        return self.finished and bool(self.flights) and not self.failures

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["passed"] = self.passed
        return d


def _malloc_trim() -> Callable[[int], int] | None:
    """glibc's ``malloc_trim`` of this process (None on a C library without it)."""
    try:
        return ctypes.CDLL(None).malloc_trim
    except (OSError, AttributeError):
        return None


_MALLOC_TRIM = _malloc_trim()


def settle_memory() -> float:
    """Settle this process's memory between two flights: unfreeze, collect every generation,
    freeze the survivors (``gc.freeze``), so that the garbage of the flight just ended (reference
    cycles) is freed now and the next flight's collections do not traverse the objects that
    outlive flights; then return the C library's free pages, in every malloc arena, to the
    system (``malloc_trim(0)``, where the C library has it). Returns the wall time it took (ms).
    Call it only where no control loop runs; undo the freezing with ``gc.unfreeze()``."""
    t0 = time.perf_counter()
    gc.unfreeze()
    gc.collect()
    gc.freeze()
    if _MALLOC_TRIM is not None:
        _MALLOC_TRIM(0)
    return (time.perf_counter() - t0) * 1000.0


def rss_kb(pid: int) -> int | None:
    """Resident set size of process ``pid`` (kB), from /proc (None where unreadable)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        return None
    return None


def rss_growth(series: Sequence[int | None], warmup: int) -> dict[str, Any]:
    """RSS figures of one process from its per-flight samples (kB): ``warm_kb`` the sample at
    the end of the warm-up (flight ``warmup``), ``max_kb`` / ``end_kb`` after it, ``growth``
    = max_kb / warm_kb - 1 (None without samples after the warm-up)."""
    vals = [v for v in series if v is not None]
    if len(vals) <= warmup or warmup < 1:
        return {"warmup_flights": warmup, "warm_kb": None, "max_kb": None, "end_kb": None,
                "first_kb": vals[0] if vals else None, "growth": None}
    warm, after = vals[warmup - 1], vals[warmup:]
    return {"warmup_flights": warmup, "first_kb": vals[0], "warm_kb": warm,
            "max_kb": max(after), "end_kb": after[-1], "growth": max(after) / warm - 1.0}


def warmup_flights(n: int, missions: int = 1) -> int:
    """Flights counted as warm-up out of ``n``: :data:`WARMUP_FRACTION` of them, at least one
    round of the ``missions`` (each mission's first flight builds its solver and caches)."""
    return max(1, missions, math.ceil(WARMUP_FRACTION * n))


def prepare(cfg: SoakConfig) -> list[Any]:
    """The missions loaded and checked (see the module docstring); BadInput otherwise."""
    if not cfg.missions:
        raise BadInput("error: no mission given")
    if cfg.duration_s is None and cfg.flights is None:
        raise BadInput("error: give --duration or --flights (a soak needs an end)")
    if cfg.duration_s is not None and not (math.isfinite(cfg.duration_s) and cfg.duration_s > 0):
        raise BadInput(f"error: --duration must be > 0 s, got {cfg.duration_s}")
    if cfg.flights is not None and cfg.flights < 1:
        raise BadInput(f"error: --flights must be >= 1, got {cfg.flights}")
    if cfg.lockstep and cfg.speed != 1.0:
        raise BadInput("error: --lockstep and --speed exclude each other (lockstep runs as "
                       "fast as the CPU allows)")
    if not (math.isfinite(cfg.max_rss_growth) and cfg.max_rss_growth >= 0):
        raise BadInput(f"error: --max-rss-growth must be >= 0, got {cfg.max_rss_growth}")
    missions = []
    for p in cfg.missions:
        try:
            m = load_for_flight(p, None, dict(cfg.mock_options))
        except MissionError as exc:
            raise BadInput(str(exc)) from None
        except (OriginError, ValueError) as exc:
            raise BadInput(f"{p}: [origin]: {exc}") from None
        plan = plan_report(m)
        if plan.refused(False):
            raise BadInput(f"{p}: mission refused: {plan.reason(False)}")
        if missions and not _same_vehicle(missions[0][0], m):
            raise BadInput(f"{p}: [vehicle] differs from {cfg.missions[0]}'s (one bundled mock "
                           "flies every mission of a soak)")
        missions.append((m, plan))
    check_run_dir(cfg.out, "--out")
    return missions


def _same_vehicle(a: Any, b: Any) -> bool:
    va, vb = a.vehicle, b.vehicle
    return (all(np.array_equal(getattr(va.model, k), getattr(vb.model, k))
                for k in ("S", "F", "u_max"))
            and (va.takeoff_altitude, va.takeoff_speed, va.land_speed, va.delay)
            == (vb.takeoff_altitude, vb.takeoff_speed, vb.land_speed, vb.delay))


def run_soak(cfg: SoakConfig, on_flight: Callable[[FlightRow], None] | None = None) -> SoakResult:
    """Fly the soak (see the module docstring) and return its account, also written to
    ``OUT/soak.json``. ``on_flight`` is given each flight's row as it ends. BadInput (nothing
    started) for a refused configuration; RuntimeError when the bundled mock does not start."""
    missions = prepare(cfg)
    cfg.out.mkdir(parents=True, exist_ok=True)
    res = SoakResult(config=_config_json(cfg))
    first = missions[0][0]
    opts = dict(cfg.mock_options)
    # the operator between flights: a fresh battery, the vehicle back on its pad
    opts["battery_swap"] = opts["carry_home"] = True
    if cfg.lockstep:
        opts["lockstep"] = True
    # the mock exits by itself well after the soak should have ended, should we be killed
    max_wall = min(cfg.duration_s * 1.5 + 600.0 if cfg.duration_s is not None else math.inf,
                   cfg.flights * 900.0 if cfg.flights is not None else math.inf)
    with bundled_mock(first.path.resolve(), cfg.speed, log_dir=cfg.out / "mock", options=opts,
                      max_wall_s=max_wall) as mock:
        shared = SharedLink(mock.gcs_url, time_scale=cfg.speed, lockstep=cfg.lockstep)
        try:
            settle_memory()  # the start-up's garbage, and the start-up's objects frozen
            _fly_all(cfg, missions, mock, shared, res, on_flight)
        finally:
            gc.unfreeze()
            shared.close()
    _finish(cfg, missions, res)
    return res


def _fly_all(cfg: SoakConfig, missions: list[Any], mock: Any, shared: Any, res: SoakResult,
             on_flight: Callable[[FlightRow], None] | None) -> None:
    """Flights until ``flights`` or ``duration_s`` is reached, soak.json after each."""
    t0 = time.monotonic()
    n = 0
    while (cfg.flights is None or n < cfg.flights) and (
            cfg.duration_s is None or time.monotonic() - t0 < cfg.duration_s):
        n += 1
        m, plan = missions[(n - 1) % len(missions)]
        rel = f"{n:04d}_{m.name}"
        t_f = time.monotonic()
        r = run_mission(m, mock.gcs_url, cfg.out / rel, time_scale=cfg.speed, plan=plan,
                        lockstep=cfg.lockstep, link_factory=shared.factory)
        check = check_record(cfg.out / rel)
        wall_s = time.monotonic() - t_f
        settle_ms = settle_memory()
        s = r.summary or {}
        row = FlightRow(
            n=n, mission=m.name, run_dir=rel, result=str(r.result), reason=r.reason,
            within_limits=bool(r.within_limits), missed_periods=int(s.get("missed_periods") or 0),
            tracking_s=float(s.get("duration_s") or 0.0), wall_s=wall_s,
            record_problems=list(check.problems), station_rss_kb=rss_kb(os.getpid()),
            mock_rss_kb=rss_kb(mock.pid), settle_ms=round(settle_ms, 2))
        res.flights.append(row)
        res.wall_s = time.monotonic() - t0
        write_json(cfg.out, res)
        if on_flight is not None:
            on_flight(row)
        if r.preflight is not None and not r.preflight.ok:
            res.stopped = f"flight {n}: {r.reason} (the vehicle would refuse every next one)"
            return


def _finish(cfg: SoakConfig, missions: list[Any], res: SoakResult) -> None:
    """RSS figures, the vehicle log's audit, the criteria; soak.json with ``finished``."""
    rows = res.flights
    warm = warmup_flights(len(rows), len(missions))
    res.rss = {"station": rss_growth([r.station_rss_kb for r in rows], warm),
               "mock": rss_growth([r.mock_rss_kb for r in rows], warm)}
    obstacles = [list(missions[(r.n - 1) % len(missions)][0].obstacles) for r in rows]
    u_max = missions[0][0].vehicle.model.u_max
    try:
        audit = audit_vehicle_log(cfg.out / "mock", list(np.broadcast_to(u_max, 4)), obstacles)
        res.vehicle_audit = {
            "setpoints": audit.setpoints, "u_max_excess": audit.u_max_excess,
            "worst_excess": list(audit.worst_excess), "armed_intervals": len(audit.flights),
            "obstacle_entries": audit.obstacle_entries,
            "min_clearance_m": _min_clearance(audit), "problems": list(audit.problems),
            "armed_s": sum(f.t_disarm_s - f.t_arm_s for f in audit.flights)}
    except (OSError, ValueError, KeyError) as exc:
        res.vehicle_audit = {"problems": [f"mock log: {type(exc).__name__}: {exc}"]}
    with_mock = cfg.out / "mock" / "summary.json"
    try:
        res.vehicle_s = float(json.loads(with_mock.read_text(encoding="utf-8"))["sim_time_s"])
    except (OSError, ValueError, KeyError) as exc:
        res.vehicle_audit.setdefault("problems", []).append(f"mock summary.json: {exc}")
    with_load = getattr(os, "getloadavg", None)
    res.load_average = list(with_load()) if with_load is not None else []
    res.failures = criteria_failures(res, cfg.max_rss_growth)
    res.finished = True
    write_json(cfg.out, res)


def _min_clearance(audit: Any) -> float | None:
    vals = [c for f in audit.flights for c in f.min_clearance_m if math.isfinite(c)]
    return min(vals) if vals else None


def criteria_failures(res: SoakResult, max_rss_growth: float) -> list[str]:
    """The soak's criteria that failed (see the module docstring), one line each."""
    out = [f"stopped early: {res.stopped}"] if res.stopped else []
    bad = [r for r in res.flights if r.result != "completed" or not r.within_limits]
    if bad:
        out.append(f"{len(bad)} flight(s) not completed within limits (first: flight "
                   f"{bad[0].n}: {bad[0].result}: {bad[0].reason})")
    inc = [r for r in res.flights if r.record_problems]
    if inc:
        out.append(f"{len(inc)} incomplete record(s) (first: {inc[0].run_dir}: "
                   f"{inc[0].record_problems[0]})")
    missed = sum(r.missed_periods for r in res.flights)
    if missed:
        out.append(f"{missed} missed control period(s)")
    va = res.vehicle_audit
    out += [f"vehicle log: {p}" for p in va.get("problems", [])]
    if va.get("u_max_excess"):
        out.append(f"{va['u_max_excess']} setpoint(s) above u_max")
    if va.get("obstacle_entries"):
        out.append(f"{va['obstacle_entries']} armed sample(s) inside an obstacle")
    for proc, fig in res.rss.items():
        g = fig.get("growth")
        if g is None:
            out.append(f"{proc} RSS: no sample after the warm-up")
        elif g > max_rss_growth:
            out.append(f"{proc} RSS grew {100 * g:.1f} % after the warm-up "
                       f"({fig['warm_kb']} -> {fig['max_kb']} kB; limit "
                       f"{100 * max_rss_growth:.0f} %)")
    return out


def _config_json(cfg: SoakConfig) -> dict[str, Any]:
    return {"missions": [str(p) for p in cfg.missions], "out": str(cfg.out),
            "duration_s": cfg.duration_s, "flights": cfg.flights, "speed": cfg.speed,
            "clock": "lockstep" if cfg.lockstep else "wall",
            "mock_options": dict(cfg.mock_options), "max_rss_growth": cfg.max_rss_growth}


def write_json(out: Path, res: SoakResult) -> None:
    """``OUT/soak.json``, replaced whole (a reader never sees half a file)."""
    tmp = out / "soak.json.tmp"
    tmp.write_text(json.dumps(res.to_json(), indent=1) + "\n", encoding="utf-8")
    tmp.replace(out / "soak.json")
