"""What a fleet of N vehicles costs one station at real time: per-vehicle step latency,
missed deadlines, and the station's and the mocks' CPU apart.

    python benchmarks/fleet_scale.py [--vehicles 1,2,4,8,16] [--speed K] [--laps L]
                                     [--json FILE] [--keep DIR]

For each N it writes a fleet file of N independent vehicles (each on its own 1 m circle of
10 s per lap at 1.5 m, homes 6 m apart on a grid four to a row, so nothing couples them but
the station's compute; the cross-vehicle term is on, as in any fleet), flies it with
``gcs run FLEET --headless --quiet --speed K`` on bundled mocks, and reads the run directory:

* per vehicle, over its control steps (control.csv, every phase): ``loop_ms`` (the step's
  latency, wall ms from the state's arrival at the station to the setpoint sent) median, p99
  and max; ``deadline_missed`` (latency over one control period in vehicle time); the NMPC's
  ``solve_ms`` p99; ``missed_periods`` (summary.json);
* CPU: the station's own (``summary.json`` ``station_cpu_s``: the station process alone) and
  each mock's (its ``mock/summary.json``), in CPU s and as a share of one core over the run's
  wall time, with the share per vehicle; the 1-minute load average before and after.

A benchmark, not a test: it asserts nothing; the figures and the machine go to docs/fleet.md.
Run it on a quiet machine (not under ``nice``: the figures are real-time ones) or read the
load average beside each figure. Every process it starts it ends: the ``gcs run`` child by
its own handle (the station ends its mocks); a run past ``--timeout`` is terminated, and its
mocks, which a terminated station leaves running, are ended by their process ids, read from
/proc before; every wait has a timeout.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import platform
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gcs.record import read_control_csv  # noqa: E402

#: Homes on a grid this far apart (m), this many to a row.
SPACING_M = 6.0
PER_ROW = 4


def fleet_text(n: int, laps: int) -> str:
    """The benchmark's fleet file: ``n`` vehicles, each on its own 1 m circle (shared ENU m)."""
    lines = [f'name = "bench{n}"', "[fleet]", "min_separation = 1.0",
             "safety_radius = 1.5", "neighbour_lambda = 300.0"]
    for i in range(n):
        x, y = SPACING_M * (i % PER_ROW), SPACING_M * (i // PER_ROW)
        lines += [
            "[[vehicles]]", f'name = "v{i:02d}"', 'connection = "mock"', f"home = [{x}, {y}, 0.0]",
            "[vehicles.trajectory]", 'type = "circle"', f"center = [{x}, {y + 1.0}, 1.5]",
            "radius = 1.0", "period = 10.0", 'yaw = { mode = "fixed", yaw_deg = 0.0 }',
            "[vehicles.plan]", f"laps = {laps}", "hold_s = 1.0",
        ]
    return "\n".join(lines) + "\n"


def _pct(a: np.ndarray, q: float) -> float | None:
    a = a[np.isfinite(a)]
    return None if a.size == 0 else round(float(np.percentile(a, q)), 3)


def vehicle_figures(vdir: Path, summary: dict[str, Any]) -> dict[str, Any]:
    """One vehicle's step figures from its control.csv and summary; its mock's CPU s."""
    cols = read_control_csv(vdir / "control.csv")
    loop = cols.get("loop_ms", np.array([]))
    missed = cols.get("deadline_missed", np.array([]))
    mock = json.loads((vdir / "mock" / "summary.json").read_text(encoding="utf-8"))
    return {
        "steps": int(loop.size),
        "loop_ms_median": _pct(loop, 50), "loop_ms_p99": _pct(loop, 99),
        "loop_ms_max": _pct(loop, 100),
        "solve_ms_p99": _pct(cols.get("solve_ms", np.array([])), 99),
        "missed_deadlines": int(np.sum(missed == 1.0)) if missed.dtype.kind == "f"
        else int(np.sum(missed == "True")),
        "missed_periods": summary.get("missed_periods"),
        "result": summary.get("result"),
        "mock_cpu_s": round(float(mock["cpu_user_s"]) + float(mock["cpu_system_s"]), 3),
    }


def _children(pid: int) -> list[int]:
    """The process ids of ``pid``'s children (Linux /proc)."""
    out: list[int] = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        with contextlib.suppress(OSError):
            out += [int(c) for c in (task / "children").read_text().split()]
    return out


def run_one(n: int, speed: float, laps: int, work: Path, timeout_s: float) -> dict[str, Any]:
    """Fly the ``n``-vehicle fleet once; its figures."""
    fleet = work / f"bench{n}.toml"
    fleet.write_text(fleet_text(n, laps), encoding="utf-8")
    out = work / f"run{n}"
    cmd = [str(Path(sys.executable).with_name("gcs")), "run", str(fleet), "--headless",
           "--quiet", "--speed", f"{speed:g}", "--out", str(out)]
    load0 = os.getloadavg()[0]
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        _, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        mocks = _children(proc.pid)  # a terminated station leaves its mocks running
        proc.terminate()
        _, err = proc.communicate(timeout=30)
        for pid in mocks:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGTERM)
    wall = time.monotonic() - t0
    load1 = os.getloadavg()[0]
    if not (out / "summary.json").is_file():  # timed out or crashed: what there is
        return {"vehicles": n, "speed": speed, "exit_code": proc.returncode,
                "wall_s": round(wall, 1), "result": "no summary", "load_before": round(load0, 2),
                "load_after": round(load1, 2), "stderr_tail": err[-400:]}
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    per = {}
    for name, vs in summary["vehicles"].items():
        try:
            per[name] = vehicle_figures(out / name, vs)
        except (OSError, ValueError, KeyError) as exc:  # a vehicle that never flew
            per[name] = {"steps": 0, "error": str(exc), "mock_cpu_s": 0.0}
    cpu = summary.get("station_cpu_s") or {}
    station = float(cpu.get("user", math.nan)) + float(cpu.get("system", math.nan))
    mocks = sum(v["mock_cpu_s"] for v in per.values())
    loops = [v for v in per.values() if v["steps"]]

    def worst(key: str) -> float | None:
        vals = [v[key] for v in loops if v[key] is not None]
        return max(vals) if vals else None

    return {
        "vehicles": n, "speed": speed, "exit_code": proc.returncode, "wall_s": round(wall, 1),
        "result": summary.get("result"), "load_before": round(load0, 2),
        "load_after": round(load1, 2), "station_cpu_s": round(station, 2),
        "mocks_cpu_s": round(mocks, 2),
        "station_core_share": round(station / wall, 3),
        "station_core_share_per_vehicle": round(station / wall / n, 4),
        "mock_core_share_per_vehicle": round(mocks / wall / n, 4),
        "steps": sum(v["steps"] for v in loops),
        "missed_deadlines": sum(v["missed_deadlines"] for v in loops),
        "loop_ms_median_max": worst("loop_ms_median"), "loop_ms_p99_max": worst("loop_ms_p99"),
        "loop_ms_max": worst("loop_ms_max"), "solve_ms_p99_max": worst("solve_ms_p99"),
        "reason": summary.get("reason"), "overload": summary.get("overload"),
        "per_vehicle": per, "stderr_tail": err[-400:] if proc.returncode else "",
    }


def _row(r: dict[str, Any]) -> str:
    if "steps" not in r:
        return (f"| {r['vehicles']} | {r['speed']:g} | {r['load_before']:.1f}-"
                f"{r['load_after']:.1f} | {r['result']} after {r['wall_s']} s (exit "
                f"{r['exit_code']}) |")
    return (f"| {r['vehicles']} | {r['speed']:g} | {r['load_before']:.1f}-{r['load_after']:.1f} "
            f"| {r['steps']} | {r['missed_deadlines']} | {r['loop_ms_median_max']} | "
            f"{r['loop_ms_p99_max']} | {r['loop_ms_max']} | {r['station_core_share']:.2f} | "
            f"{100 * r['station_core_share_per_vehicle']:.1f} % | "
            f"{100 * r['mock_core_share_per_vehicle']:.1f} % | {r['result']} |")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", default="1,2,4,8,16", help="comma-separated fleet sizes")
    ap.add_argument("--speed", type=float, default=1.0, help="every mock's --speed")
    ap.add_argument("--laps", type=int, default=2, help="laps of each 10 s circle")
    ap.add_argument("--json", type=Path, default=None, help="write every figure here")
    ap.add_argument("--keep", type=Path, default=None, help="keep the run directories here")
    ap.add_argument("--timeout", type=float, default=900.0, help="wall s per fleet run")
    ns = ap.parse_args(argv)
    sizes = [int(x) for x in ns.vehicles.split(",") if x.strip()]
    if not sizes or not all(1 <= n <= 16 for n in sizes):
        ap.error("--vehicles: sizes 1..16")
    results = []
    print(f"# {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, Python "
          f"{platform.python_version()}")
    print("| vehicles | speed | load | steps | missed deadlines | latency median ms (worst "
          "vehicle) | p99 ms (worst) | max ms | station cores | station per vehicle | mock per "
          "vehicle | result |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory(prefix="fleet_bench_") as tmp:
        work = ns.keep if ns.keep is not None else Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        for n in sizes:
            r = run_one(n, ns.speed, ns.laps, work, ns.timeout)
            results.append(r)
            print(_row(r), flush=True)
    if ns.json is not None:
        ns.json.write_text(json.dumps({"machine": platform.uname()._asdict(),
                                       "python": platform.python_version(),
                                       "results": results}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
