"""The flights of the SITL suite, shared by the PX4 and the ArduCopter tests (docs/sitl.md)."""

from __future__ import annotations

import csv
import json
import math
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
from sitl_checks import (
    GCS,
    ROOT,
    check_tlog,
    flight_figures,
    fly,
    gcs,
    record,
    run_dir,
    watch_after_kill,
)

from gcs.mission import load_mission

#: Wall seconds a single flight may take (ArduCopter needs ~42 s before GUIDED arms).
FLIGHT_TIMEOUT_S = 360.0


#: Wall seconds a log download may take (PX4 SIH logs ~0.25 MB/s of flight; ~0.33 MB/s pulled).
PULL_TIMEOUT_S = 600.0
#: The largest relative difference (onboard - tlog) / tlog of an axis's gain between the fits
#: of one excitation's tlog and its onboard log (measured 2.1 % at most, docs/vehicle-files.md)
GAIN_AGREEMENT = 0.05


def mission_flight(autopilot: str, connect: str, name: str, expect_ok: bool = True,
                   pull_log: bool = False) -> dict:
    """Fly ``missions/NAME.toml``, check its tlog (sitl_checks), record the figures; asserts
    exit 0 when ``expect_ok``. With ``pull_log`` the run is ``gcs run --pull-log``: the
    vehicle's own log of the flight must be in RUN_DIR/onboard/, whole (no ``.partial``) and of
    the autopilot's format. Returns the figures."""
    from gcs.identify.onboard import LogKind, sniff

    mission = load_mission(ROOT / "missions" / f"{name}.toml")
    tag = f"{autopilot}_{name}" + ("_pull_log" if pull_log else "")
    proc, out, summary = fly(f"missions/{name}.toml", connect, tag,
                             FLIGHT_TIMEOUT_S + (PULL_TIMEOUT_S if pull_log else 0.0),
                             ["--pull-log"] if pull_log else None)
    fig = flight_figures(tag, proc, out, summary)
    try:
        fig.update(check_tlog(out / "telemetry.tlog",
                              np.asarray(mission.vehicle.model.u_max), list(mission.obstacles)))
        if pull_log:
            logs = sorted((out / "onboard").glob("*"))
            fig["onboard"] = [(p.name, p.stat().st_size) for p in logs]
    finally:
        record(fig)
    if expect_ok:
        assert proc.returncode == 0, fig
    if pull_log:
        want = LogKind.ULOG if autopilot == "px4" else LogKind.DATAFLASH
        (log,) = [p for p in (out / "onboard").glob("*") if not p.name.endswith(".json")]
        assert not log.name.endswith(".partial") and sniff(log) is want, fig
    return fig


def identify_flight(autopilot: str, connect: str) -> dict:
    """``gcs identify --fly missions/circle.toml --connect URL --out DIR --json FIT``: the
    excitation flown, its tlog checked, the fit's per-axis figures recorded; asserts exit 0
    and a fit on x, y, z and yaw."""
    mission = load_mission(ROOT / "missions" / "circle.toml")
    out = run_dir(f"{autopilot}_identify")
    fit_json = out.with_suffix(".fit.json")
    proc = gcs(["identify", "--fly", "missions/circle.toml", "--connect", connect,
                "--out", str(out), "--json", str(fit_json)], FLIGHT_TIMEOUT_S)
    fig = {"flight": f"{autopilot}_identify", "run_dir": str(out.relative_to(ROOT)),
           "exit_code": proc.returncode, "stderr_tail": proc.stderr.strip().splitlines()[-3:]}
    try:
        fig.update(check_tlog(out / "telemetry.tlog",
                              np.asarray(mission.vehicle.model.u_max), []))
        if fit_json.exists():
            fig["fit"] = json.loads(fit_json.read_text())
        if proc.returncode == 0:
            fig["onboard"] = _onboard_fit(connect, out, fig["fit"]["axes"])
    finally:
        record(fig)
    assert proc.returncode == 0, fig
    ob = fig["onboard"]
    assert ob["pull_exit"] == 0 and ob["fit_exit"] == 0, fig
    for ax, (d_tau, d_gain) in ob["difference"].items():
        assert abs(d_gain) <= GAIN_AGREEMENT, (ax, d_tau, d_gain, fig)
    return fig


def _onboard_fit(connect: str, out: Path, tlog_axes: dict) -> dict:
    """``gcs logs pull`` the vehicle's log of the flight just flown into OUT/pulled, fit it
    (``gcs identify LOG --json``); the per-axis (tau, gain) relative differences to the
    tlog's fit ``tlog_axes``. Figures: exit codes, file, seconds to pull, fits, differences."""
    t0 = time.monotonic()
    pull = gcs(["logs", "pull", "--connect", connect, "--out", str(out / "pulled")],
               PULL_TIMEOUT_S)
    fig: dict = {"pull_exit": pull.returncode, "pull_s": round(time.monotonic() - t0, 1),
                 "pull_tail": pull.stdout.strip().splitlines()[-1:]}
    logs = [p for p in (out / "pulled").glob("*") if p.suffix in (".ulg", ".bin")]
    if pull.returncode != 0 or len(logs) != 1:
        return fig | {"fit_exit": None, "difference": {}}
    fit_json = out / "pulled" / "fit.json"
    ident = gcs(["identify", str(logs[0]), "--json", str(fit_json)], FLIGHT_TIMEOUT_S)
    fig |= {"file": logs[0].name, "bytes": logs[0].stat().st_size, "fit_exit": ident.returncode}
    if ident.returncode != 0:
        return fig | {"difference": {}}
    axes = json.loads(fit_json.read_text())["axes"]
    fig["fit"] = axes
    fig["difference"] = {
        ax: (round(axes[ax]["tau_s"] / tlog_axes[ax]["tau_s"] - 1, 4),
             round(axes[ax]["gain"] / tlog_axes[ax]["gain"] - 1, 4))
        for ax in tlog_axes if ax in axes}
    return fig


def _wait_rows(path: Path, n: int, proc: subprocess.Popen, timeout_s: float) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if path.exists():
            with open(path, newline="") as fh:
                if sum(1 for _ in csv.reader(fh)) > n:
                    return
        assert proc.poll() is None, f"gcs exited {proc.returncode} before tracking"
        time.sleep(0.2)
    raise AssertionError(f"{path}: fewer than {n} rows after {timeout_s:.0f} s")


def kill_flight(autopilot: str, connect: str, mission: str = "circle") -> dict:
    """Fly ``missions/MISSION.toml``, SIGKILL the station 2 s into tracking (100 control rows
    at 50 Hz), listen on its port 25 s: the vehicle must be below 0.2 m/s horizontally within
    10 s, by its own failsafe (no station). Figures (times after the kill) recorded."""
    out = run_dir(f"{autopilot}_kill")
    proc = subprocess.Popen([*GCS, "run", f"missions/{mission}.toml", "--headless",
                             "--connect", connect, "--out", str(out), "--quiet"], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        _wait_rows(out / "control.csv", 100, proc, FLIGHT_TIMEOUT_S)
        proc.send_signal(signal.SIGKILL)
        t_kill = time.time()
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    seen = watch_after_kill(connect, t_kill)
    fig = {"flight": f"{autopilot}_kill", "run_dir": str(out.relative_to(ROOT)), **seen}
    record(fig)
    assert seen["samples"] > 100, fig
    assert seen["stopped_after_s"] is not None and seen["stopped_after_s"] < 10.0, fig
    return fig


def fleet_flight(connects: list[str]) -> dict:
    """fleets/swap.toml with each vehicle's ``connection`` set to ``connects`` (PX4 -i 0/1),
    flown headless; every vehicle's tlog checked; figures (separation) recorded."""
    text = (ROOT / "fleets" / "swap.toml").read_text()
    parts = text.split('connection = "mock"')
    assert len(parts) == 3, "fleets/swap.toml: expected two mock connections"
    text = parts[0] + f'connection = "{connects[0]}"' + parts[1] + \
        f'connection = "{connects[1]}"' + parts[2]
    out = run_dir("px4_fleet")
    fleet_file = out.with_suffix(".toml")
    fleet_file.parent.mkdir(parents=True, exist_ok=True)
    fleet_file.write_text(text)
    proc = gcs(["run", str(fleet_file), "--headless", "--out", str(out)], FLIGHT_TIMEOUT_S)
    summ = out / "summary.json"
    summary = json.loads(summ.read_text()) if summ.exists() else {}
    fig = {"flight": "px4_fleet", "run_dir": str(out.relative_to(ROOT)),
           "exit_code": proc.returncode, "min_separation_m": summary.get("min_separation_m"),
           "pairs": summary.get("pairs"), "rmse_m": summary.get("rmse_m"),
           "stderr_tail": proc.stderr.strip().splitlines()[-3:]}
    try:
        mission = load_mission(ROOT / "missions" / "circle.toml")  # u_max of the default quad
        for name in ("a", "b"):
            fig[f"tlog_{name}"] = check_tlog(out / name / "telemetry.tlog",
                                             np.asarray(mission.vehicle.model.u_max), [],
                                             sysid=1 if name == "a" else 2)
    finally:
        record(fig)
    assert proc.returncode == 0, fig
    return fig


#: The frame agreement the issue asks of a geographic mission on a real autopilot: the
#: station's projection of the vehicle's GLOBAL_POSITION_INT against its LOCAL_POSITION_NED.
FRAME_AGREEMENT_M = 0.5
#: Largest time_boot_ms difference (ms) of a GLOBAL_POSITION_INT and LOCAL_POSITION_NED pair.
PAIR_MS = 25


def geo_flight(autopilot: str, connect: str) -> dict:
    """``gcs import tests/gcs/data/geo_mission.plan`` (a QGroundControl plan: take-off,
    waypoints, a loiter, a speed change, a landing, inclusion and exclusion fences, rally
    points) placed at the vehicle's EKF origin (``[origin] source = "gps_global_origin"``,
    read at connect), flown headless. Checks: exit 0, the tlog checks, every fence kept by the
    vehicle's own positions while armed, every waypoint reached within 0.5 m, and the local
    frame: the vehicle's GLOBAL_POSITION_INT projected by the station
    (controller.geodetic.geo_to_enu at the mission's origin) against the LOCAL_POSITION_NED of
    the same instant (time_boot_ms) within FRAME_AGREEMENT_M while armed."""
    from tlog_flight import armed_flight, fence_margin

    from controller.geodetic import GeoPoint
    from gcs.mission_import.cmd import import_file

    out = run_dir(f"{autopilot}_geo")
    text = import_file(ROOT / "tests" / "gcs" / "data" / "geo_mission.plan")[0]
    head = "[origin]\nlat = 47.397742\nlon = 8.545594\nalt = 488.0"
    assert head in text, "the imported plan's origin block changed"
    path = out.with_suffix(".toml")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text.replace(head, '[origin]\nsource = "gps_global_origin"'))
    proc = gcs(["run", str(path), "--headless", "--connect", connect, "--out", str(out)],
               FLIGHT_TIMEOUT_S)
    summ = out / "summary.json"
    summary = json.loads(summ.read_text()) if summ.exists() else {}
    fig = flight_figures(f"{autopilot}_geo", proc, out, summary)
    try:
        o = summary.get("origin") or {}
        fig["origin"] = o
        if proc.returncode == 0:
            origin = GeoPoint(float(o["lat"]), float(o["lon"]), float(o["alt"]))
            m = load_mission(path, origin=origin)
            fig.update(check_tlog(out / "telemetry.tlog",
                                  np.asarray(m.vehicle.model.u_max), list(m.obstacles)))
            fl = armed_flight(out / "telemetry.tlog")
            fig["fence_margin_m"] = {f.name: round(float(fence_margin(fl.p, f).min()), 3)
                                     for f in m.safety.fences}
            fig["waypoint_miss_m"] = [round(float(np.min(np.linalg.norm(fl.p - wp, axis=1))), 3)
                                      for wp in m.reference.path.points]
            fig["frame_diff_m"] = _frame_agreement(out / "telemetry.tlog", origin)
    finally:
        record(fig)
    assert proc.returncode == 0, fig
    assert all(v > 0.0 for v in fig["fence_margin_m"].values()), fig
    assert max(fig["waypoint_miss_m"]) < 0.5, fig
    assert fig["frame_diff_m"]["pairs"] > 20, fig
    assert fig["frame_diff_m"]["max"] < FRAME_AGREEMENT_M, fig
    return fig


def _frame_agreement(tlog: Path, origin) -> dict:
    """Horizontal distance between geo_to_enu(origin, GLOBAL_POSITION_INT) and the
    LOCAL_POSITION_NED (as ENU) nearest in time_boot_ms (within PAIR_MS: at most 2 cm of
    motion at the mission's 0.8 m/s), while armed: pairs, median, max (m)."""
    from tlog_flight import tlog_messages

    from controller.geodetic import geo_to_enu

    glob: dict[int, tuple[float, float]] = {}
    loc: dict[int, tuple[float, float]] = {}
    armed = False
    for m in tlog_messages(tlog):
        if m.get_srcSystem() != 1:
            continue
        kind = m.get_type()
        if kind == "HEARTBEAT" and m.get_srcComponent() == 1:
            armed = bool(m.base_mode & 128)
        elif armed and kind == "GLOBAL_POSITION_INT":
            glob[m.time_boot_ms] = (m.lat / 1e7, m.lon / 1e7)
        elif armed and kind == "LOCAL_POSITION_NED":
            loc[m.time_boot_ms] = (m.y, m.x)  # NED -> ENU (east, north)
    d = []
    lt = np.asarray(sorted(loc))
    for t in sorted(glob):  # the LOCAL_POSITION_NED nearest in time, within PAIR_MS
        if lt.size == 0:
            break
        j = int(np.argmin(np.abs(lt - t)))
        if abs(int(lt[j]) - t) > PAIR_MS:
            continue
        e = geo_to_enu(origin, glob[t][0], glob[t][1], origin.alt)
        east, north = loc[int(lt[j])]
        d.append(math.hypot(e[0] - east, e[1] - north))
    if not d:
        return {"pairs": 0, "median": None, "max": None}
    return {"pairs": len(d), "median": round(float(np.median(d)), 3),
            "max": round(float(np.max(d)), 3)}
