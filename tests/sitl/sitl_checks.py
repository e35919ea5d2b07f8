"""Fly the station against a real SITL and judge the flight from the station's own tlog
(the opt-in ``make test-sitl`` suite, docs/sitl.md).

Checks (every flight): every setpoint the station sent is BODY_NED velocity + yaw rate
(coordinate_frame 8, type_mask 1479) within the mission's u_max (float32 rounding allowed);
between the vehicle's arming and disarming (its own HEARTBEAT armed flag) its reported
positions stay outside every obstacle's physical surface; the last vehicle HEARTBEAT is
disarmed and the last EXTENDED_SYS_STATE is ON_GROUND. The figures (exit code, RMSE, ...) are
appended to ``runs/sitl/figures.jsonl`` (one JSON object a line).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests" / "integration"))
from tlog_flight import armed_flight, sphere_or_cylinder_clearance, tlog_messages  # noqa: E402

from controller.frames import body_ned_setpoint_to_command  # noqa: E402

RUNS = ROOT / "runs" / "sitl"
GCS = [sys.executable, "-m", "gcs.cli"]
BODY_NED, VEL_YAWRATE_MASK = 8, 1479


def run_dir(tag: str) -> Path:
    """A fresh run directory ``runs/sitl/TAG_UTC`` (kept: the recordings of docs/sitl.md)."""
    RUNS.mkdir(parents=True, exist_ok=True)
    return RUNS / f"{tag}_{time.strftime('%Y%m%dT%H%M%SZ', time.gmtime())}"


def gcs(args: list[str], timeout_s: float) -> subprocess.CompletedProcess:
    """Run ``gcs ARGS`` from the repository root; stdout/stderr captured; TimeoutExpired
    propagates after ``timeout_s`` (the child is killed)."""
    return subprocess.run([*GCS, *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout_s)


def record(figures: dict) -> None:
    """Append ``figures`` to ``runs/sitl/figures.jsonl``."""
    RUNS.mkdir(parents=True, exist_ok=True)
    with open(RUNS / "figures.jsonl", "a", encoding="utf-8") as fh:
        fh.write(json.dumps(figures) + "\n")


def check_tlog(tlog: Path, u_max: np.ndarray, obstacles: list, sysid: int = 1) -> dict:
    """The checks of the module docstring on ``tlog`` for vehicle ``sysid``; returns figures
    (setpoints, max |u| per axis, min clearance per obstacle, armed samples)."""
    n_sp, max_u = 0, np.zeros(4)
    last_hb = last_ess = None
    for m in tlog_messages(tlog):
        kind, src = m.get_type(), m.get_srcSystem()
        if kind == "SET_POSITION_TARGET_LOCAL_NED" and src == 255:
            if m.target_system != sysid:
                continue
            assert m.coordinate_frame == BODY_NED, f"setpoint frame {m.coordinate_frame}"
            assert m.type_mask == VEL_YAWRATE_MASK, f"setpoint type_mask {m.type_mask}"
            u = body_ned_setpoint_to_command(m.vx, m.vy, m.vz, m.yaw_rate)
            assert np.all(np.isfinite(u))
            assert np.all(np.abs(u) <= u_max * (1 + 1e-6)), f"setpoint {u} over {u_max}"
            n_sp += 1
            max_u = np.maximum(max_u, np.abs(u))
        elif src == sysid and kind == "HEARTBEAT" and m.get_srcComponent() == 1:
            last_hb = m
        elif src == sysid and kind == "EXTENDED_SYS_STATE":
            last_ess = m
    assert n_sp > 0, "no setpoints in the tlog"
    assert last_hb is not None and not last_hb.base_mode & 128, "the vehicle ended armed"
    assert last_ess is not None and last_ess.landed_state == 1, "the vehicle ended not landed"
    fl = armed_flight(tlog)  # one vehicle per tlog (a fleet records one per vehicle)
    clear: list[float] = []
    assert fl.armed_ever and fl.disarm_wall is not None and fl.p.shape[0] > 50
    for ob in obstacles:
        c = float(np.min(sphere_or_cylinder_clearance(fl.p, ob)))
        assert c > 0.0, f"between arming and disarm the vehicle entered {ob.name} ({c:.3f} m)"
        clear.append(round(c, 3))
    return {"setpoints": n_sp, "max_abs_u": np.round(max_u, 3).tolist(),
            "min_clearance_m": clear}


def fly(mission_path: str, connect: str, tag: str, timeout_s: float = 300.0,
        extra: list[str] | None = None) -> tuple[subprocess.CompletedProcess, Path, dict]:
    """``gcs run MISSION --headless --connect URL --out runs/sitl/TAG_UTC``; returns the
    process, the run directory and its summary.json (empty if none)."""
    out = run_dir(tag)
    proc = gcs(["run", mission_path, "--headless", "--connect", connect, "--out", str(out),
                *(extra or [])], timeout_s)
    summ = out / "summary.json"
    summary = json.loads(summ.read_text()) if summ.exists() else {}
    return proc, out, summary


def flight_figures(tag: str, proc: subprocess.CompletedProcess, out: Path,
                   summary: dict) -> dict:
    """The figures of one flight for :func:`record`."""
    def num(key: str) -> float | None:
        v = summary.get(key)
        return round(float(v), 4) if isinstance(v, int | float) and math.isfinite(v) else None

    return {"flight": tag, "run_dir": str(out.relative_to(ROOT)), "exit_code": proc.returncode,
            "result": summary.get("result"), "reason": summary.get("reason"),
            "rmse_m": num("rmse_m"), "max_err_m": num("max_err_m"),
            "stderr_tail": proc.stderr.strip().splitlines()[-3:]}


def watch_after_kill(connect: str, t_kill: float, window_s: float = 25.0,
                     stop_speed: float = 0.2) -> dict:
    """Listen on ``connect`` (the killed station's port) for ``window_s`` s after the kill at
    wall time ``t_kill``. Returns (s after the kill, None: not seen): ``stopped_after_s`` (the
    horizontal speed from LOCAL_POSITION_NED below ``stop_speed`` m/s from then on for >= 1 s),
    ``mode_change_after_s`` (the first HEARTBEAT custom_mode other than the one at the kill),
    ``landed_after_s`` (EXTENDED_SYS_STATE ON_GROUND), ``disarmed_after_s``; ``modes`` (the
    custom_mode values in order), ``armed_end``, ``samples``."""
    mav = mavutil.mavlink_connection(connect, dialect="common", source_system=254)
    samples: list[tuple[float, float]] = []
    modes: list[int] = []
    out: dict = {"mode_change_after_s": None, "landed_after_s": None, "disarmed_after_s": None}
    armed = None
    try:
        t_end = time.time() + window_s
        while time.time() < t_end:
            m = mav.recv_match(blocking=True, timeout=0.5)
            if m is None or m.get_srcSystem() != 1:
                continue
            t = round(time.time() - t_kill, 2)
            if m.get_type() == "LOCAL_POSITION_NED":
                samples.append((t, math.hypot(m.vx, m.vy)))
            elif m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
                if modes and modes[-1] != m.custom_mode and out["mode_change_after_s"] is None:
                    out["mode_change_after_s"] = t
                if not modes or modes[-1] != m.custom_mode:
                    modes.append(int(m.custom_mode))
                now = bool(m.base_mode & 128)
                if armed and not now and out["disarmed_after_s"] is None:
                    out["disarmed_after_s"] = t
                armed = now
            elif (m.get_type() == "EXTENDED_SYS_STATE" and m.landed_state == 1
                  and out["landed_after_s"] is None):
                out["landed_after_s"] = t
    finally:
        mav.close()
    stopped = None
    for i, (t, _v) in enumerate(samples):
        rest = [v for tt, v in samples[i:] if tt <= t + 1.0]
        if rest and max(rest) < stop_speed and samples[-1][0] >= t + 1.0:
            stopped = t
            break
    return {"stopped_after_s": stopped, **out, "modes": modes, "armed_end": armed,
            "samples": len(samples)}
