"""One campaign trial -> one metrics row, in ``sim`` or ``mock`` mode.

A :class:`TrialTask` is everything a worker needs (plain data, picklable for Ray): the trial
id, its mission text (the variant it flies, see ``campaign.spec.mission_variant``), the path
where that text is kept for reproduction, its parameters and seed, its run directory.
:func:`run_trial` returns a row (dict) with the keys of ``summary.json`` (``result``,
``reason``, ``within_limits``, ``rmse_m``, ``max_err_m``, ``yaw_rmse_rad``,
``min_clearance_m``, ``max_abs_u``, ``u_max``, ``u_max_violations``, ``fallbacks``,
``solve_ms_median``, ``solve_ms_p99``, ``duration_s``, ``missed_periods``,
``missed_deadlines``, ``steps``) plus ``status`` ("ok", "errored", "timeout"), ``error``,
``success``, ``wall_s`` and ``worker``.

**sim** (``controller.simulate``, no MAVLink): the NMPC of the mission flies the mission's
plan from the state it would start tracking from in a real flight — at home at the take-off
altitude, at rest, facing the reference's initial heading — for ``plan`` tracking seconds.
Wind, gusts (sigma, 2 s correlation time as the mock's) and mismatch (plant S, F x (1 + F))
are ``controller.simulate``'s. Noise, loss and latency act between plant and controller
(:class:`SimLink`): the controller sees the true state plus Gaussian noise on position and
velocity (the mock's ``--noise``); each control period's state message and setpoint are lost
with probability ``loss`` (a lost state: the controller works from the last one received; a
lost setpoint: the plant keeps the previous input, as PX4 does until COM_OF_LOSS_T); the
round trip 2 x ``latency_ms`` becomes a measurement delay rounded to whole control periods
(row key ``sim_delay_steps``; the state and the reference time the controller uses are that
many periods old). The station's limits are evaluated like the safety monitor's: a tracking
error above ``max_tracking_error``, leaving the geofence or exceeding ``max_altitude`` makes the
result "aborted" (reason names the first breach and its time); the metrics cover the whole
simulated run. The mission's ``deadline_ms`` does not trigger the fallback offline: a sim
trial's flight must not depend on how loaded the machine running it is (the workers share
it), so the same seed always gives the same flight. ``missed_deadlines`` counts the steps
whose solve took longer than ``deadline_ms`` (or delta) — the steps that would have missed
it at real time on this machine — and ``missed_periods`` is None (an offline loop cannot
miss one).

**mock**: ``python -m gcs.cli run MISSION --headless --speed K --mock-option ... --out DIR``
as a subprocess (the full station against the bundled mock), and its ``summary.json``; plus
``min_clearance_flight_m``, the true clearance over the whole flight (take-off to landing) from
the mock's own ``state.csv``. With ``[mock] clock = "lockstep"`` the station flies in the
worker's process (:mod:`campaign.lockstep_trial`: start-up paid once per worker; the same
flight as the row's ``gcs run --lockstep`` command), and the row adds the figures computed from
the vehicle's own log.
"""

from __future__ import annotations

import contextlib
import csv
import ctypes
import hashlib
import json
import math
import os
import shlex
import signal
import socket
import subprocess
import sys
import time
from collections import OrderedDict
from dataclasses import dataclass, field, replace
from enum import StrEnum
from pathlib import Path
from typing import Any

import numpy as np

from campaign.spec import CampaignMode
from controller.simulate import GustModel, simulate
from gcs.mission import MissionError, parse_mission

#: Repository root (for the subprocess's PYTHONPATH).
REPO_ROOT = Path(__file__).resolve().parent.parent
#: Keys of summary.json kept in a row (plus missed_periods / missed_deadlines / steps).
SUMMARY_KEYS = (
    "result", "reason", "within_limits", "rmse_m", "max_err_m", "yaw_rmse_rad",
    "min_clearance_m", "max_abs_u", "u_max", "u_max_violations", "fallbacks",
    "solve_ms_median", "solve_ms_p99", "duration_s", "missed_periods", "missed_deadlines",
    "steps",
)
#: Gust correlation time (s): the mock's fixed value.
GUST_TAU_S = 2.0


class TrialStatus(StrEnum):
    """A row's ``status``: whether the trial ran to a result."""

    #: it flew (completed, aborted or failed: ``result`` says which)
    OK = "ok"
    #: it could not run: an invalid mission, a crash, a dead worker
    ERRORED = "errored"
    #: no result within ``timeout_s``
    TIMEOUT = "timeout"


@dataclass(frozen=True)
class TrialTask:
    """What one trial needs. ``mission_file``: where ``mission_text`` is (or is written) —
    the file the reproducing ``gcs run`` command names; ``run_dir``: the trial's directory."""

    trial_id: str
    mode: CampaignMode
    mission_text: str
    mission_file: str
    params: dict[str, Any]
    seed: int
    run_dir: str
    speed: float = 4.0
    timeout_s: float = 600.0
    lockstep: bool = False
    extra: dict[str, Any] = field(default_factory=dict)


def mock_options(params: dict[str, Any], seed: int) -> list[str]:
    """``KEY=VALUE`` sitl-mock options (``gcs run --mock-option``) for a trial's factors."""
    out: list[str] = []
    w = [float(a) for a in params.get("wind", (0.0, 0.0, 0.0))]
    if any(w):
        out.append("wind=" + ",".join(f"{a:.6g}" for a in w))
    for key in ("gust", "mismatch", "noise", "loss", "latency_ms"):
        v = float(params.get(key, 0.0))
        if v:
            out.append(f"{key}={v:.6g}")
    plant = params.get("plant", "model")
    if plant != "model":
        out.append(f"plant={plant}")
    out.append(f"seed={int(seed)}")
    return out


def gcs_run_args(
    mission_file: str | Path, speed: float, params: dict[str, Any], seed: int, out: str | Path,
    lockstep: bool = False,
) -> list[str]:
    """Arguments after ``gcs`` that fly this trial with the station against the bundled mock
    (``lockstep``: ``--lockstep`` instead of ``--speed``)."""
    clock = ["--lockstep"] if lockstep else ["--speed", f"{speed:g}"]
    args = ["run", str(mission_file), "--headless", *clock]
    for opt in mock_options(params, seed):
        args += ["--mock-option", opt]
    return args + ["--out", str(out)]


def gcs_run_command(
    mission_file: str | Path, speed: float, params: dict[str, Any], seed: int, out: str | Path,
    lockstep: bool = False,
) -> str:
    """The shell command line (``gcs run ...``) reproducing a trial on the bundled mock."""
    return shlex.join(["gcs", *gcs_run_args(mission_file, speed, params, seed, out, lockstep)])


def mission_sha(text: str) -> str:
    """Content address of a mission variant (first 12 hex digits of its SHA-256)."""
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def _worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def _finite(v: Any) -> Any:
    if isinstance(v, float | np.floating):
        f = float(v)
        return f if math.isfinite(f) else None
    if isinstance(v, list | tuple | np.ndarray):
        return [_finite(a) for a in v]
    if isinstance(v, np.integer):
        return int(v)
    return v


def run_trial(task: TrialTask) -> dict[str, Any]:
    """Run one trial (either mode) and return its row; failures inside the trial (an invalid
    mission, a crashed subprocess, the trial's own timeout) are rows with status "errored" or
    "timeout", never exceptions. A worker that dies is the runner's to record."""
    t0 = time.monotonic()
    try:
        if task.mode == CampaignMode.SIM:
            row = run_sim_trial(task)
        elif task.mode == CampaignMode.MOCK:
            row = run_mock_trial(task)
        else:
            raise ValueError(f"unknown mode {task.mode!r}")
    except Exception as exc:  # a trial must always come back as a row
        row = {"status": TrialStatus.ERRORED, "error": f"{type(exc).__name__}: {exc}"}
    row.setdefault("status", TrialStatus.OK)
    row.setdefault("error", None)
    row["success"] = bool(
        row["status"] == TrialStatus.OK and row.get("result") == "completed"
        and row.get("within_limits")
    )
    row["wall_s"] = time.monotonic() - t0
    row["worker"] = _worker_name()
    return {k: _finite(v) for k, v in row.items()}


def _ensure_mission_file(task: TrialTask) -> Path:
    p = Path(task.mission_file)
    if not p.exists() or p.read_text(encoding="utf-8") != task.mission_text:
        p.parent.mkdir(parents=True, exist_ok=True)
        tmp = p.with_suffix(f".tmp{os.getpid()}")
        tmp.write_text(task.mission_text, encoding="utf-8")
        tmp.replace(p)
    return p


# ---------------------------------------------------------------------------------- sim mode


class _LinkRecord:
    """A controller record with ``u`` replaced by what reached the plant."""

    def __init__(self, rec: Any, u: np.ndarray, lost_setpoint: bool, stale: bool) -> None:
        self._rec = rec
        self.u = u
        self.lost_setpoint = lost_setpoint
        self.stale_state = stale

    def __getattr__(self, name: str) -> Any:
        return getattr(self._rec, name)


class SimLink:
    """Sensor and link effects between the plant and a controller in sim mode (see the module
    docstring): noise sigma (m, m/s) on position and velocity, per-period loss probability of
    the state message and of the setpoint, and a measurement delay of ``delay_steps`` control
    periods (the state and reference time are that old). Deterministic for a given ``seed``."""

    def __init__(
        self, inner: Any, noise: float, loss: float, delay_steps: int, delta: float, seed: int
    ) -> None:
        if noise < 0 or not 0 <= loss < 1 or delay_steps < 0:
            raise ValueError(f"bad link settings noise={noise} loss={loss} delay={delay_steps}")
        self.inner = inner
        self.model = inner.model
        self.noise, self.loss, self.delay_steps, self.delta = noise, loss, delay_steps, delta
        self.seed = seed
        self.reset()

    def reset(self) -> None:
        if hasattr(self.inner, "reset"):
            self.inner.reset()
        self.rng = np.random.default_rng([self.seed, 0x51A1])
        self.sent: list[tuple[float, np.ndarray, bool]] = []  # (t, measured x, lost)
        self.received: tuple[float, np.ndarray] | None = None
        self.last_u: np.ndarray = np.zeros(4)
        self.lost_states = 0
        self.lost_setpoints = 0

    def step(self, x: np.ndarray, t: float, reference: Any) -> Any:
        meas = np.array(x, dtype=float)
        if self.noise > 0:
            meas[0:3] += self.rng.normal(0.0, self.noise, 3)
            # isotropic noise on the world velocity is isotropic on the yaw-rotated body one
            meas[4:7] += self.rng.normal(0.0, self.noise, 3)
        lost_state = self.loss > 0 and bool(self.rng.random() < self.loss)
        lost_sp = self.loss > 0 and bool(self.rng.random() < self.loss)
        self.sent.append((t, meas, lost_state))
        k = len(self.sent) - 1 - self.delay_steps
        stale = True
        if k >= 0:
            t_k, m_k, lost_k = self.sent[k]
            if not lost_k:
                self.received, stale = (t_k, m_k), False
            else:
                self.lost_states += 1
        if self.received is None:  # before the first message arrives: hovering at the start
            self.received = (self.sent[0][0], self.sent[0][1])
        t_meas, x_meas = self.received
        rec = self.inner.step(x_meas.copy(), t_meas, reference)
        u = np.asarray(rec.u, dtype=float).reshape(4)
        if lost_sp:
            self.lost_setpoints += 1
            u = self.last_u
        self.last_u = u
        return _LinkRecord(rec, u.copy(), lost_sp, stale)


_CONTROLLERS: OrderedDict[str, Any] = OrderedDict()


def _controller_for(mission: Any, text: str) -> Any:
    """NmpcController for a mission variant, reused across trials in this worker (LRU of 8;
    ``simulate`` resets it before each run). The mission's ``deadline_ms`` is not applied
    offline (see the module docstring)."""
    # lazy: CasADi (controller.nmpc) only in sim-mode trials; a mock-mode worker never builds
    # a controller
    from controller.nmpc import NmpcController

    key = mission_sha(text)
    if key in _CONTROLLERS:
        _CONTROLLERS.move_to_end(key)
        return _CONTROLLERS[key]
    cfg = replace(mission.controller, deadline_s=None)
    ctrl = NmpcController(mission.vehicle.model, cfg, list(mission.obstacles))
    _CONTROLLERS[key] = ctrl
    while len(_CONTROLLERS) > 8:
        _CONTROLLERS.popitem(last=False)
    return ctrl


def sim_delay_steps(latency_ms: float, delta: float) -> int:
    """Round trip 2 x latency (ms) in whole control periods of ``delta`` s."""
    return int(round(2.0 * latency_ms / 1000.0 / delta))


def _first_breach(res: Any, mission: Any) -> str:
    lim = mission.safety
    err = res.pos_err
    pos = res.x[:, 0:3]
    for k in range(len(res.t)):
        t = float(res.t[k])
        if err[k] > lim.max_tracking_error:
            return (f"tracking error {err[k]:.2f} m > {lim.max_tracking_error} m at t={t:.2f} s "
                    "(the station would abort here)")
        if np.any(pos[k] < lim.geofence_min) or np.any(pos[k] > lim.geofence_max):
            return f"left the geofence at t={t:.2f} s (the station would abort here)"
        if pos[k, 2] > lim.max_altitude:
            return f"above max_altitude {lim.max_altitude} m at t={t:.2f} s"
    return ""


def run_sim_trial(task: TrialTask) -> dict[str, Any]:
    """A trial in sim mode (see the module docstring); writes its run directory."""
    p = task.params
    try:
        mission = parse_mission(task.mission_text, task.mission_file)
    except MissionError as exc:
        return {"status": TrialStatus.ERRORED, "error": f"invalid mission: {exc}"}
    cfg = mission.controller
    delta = float(cfg.delta)
    ctrl = _controller_for(mission, task.mission_text)
    delay = sim_delay_steps(float(p.get("latency_ms", 0.0)), delta)
    link = SimLink(ctrl, float(p.get("noise", 0.0)), float(p.get("loss", 0.0)), delay, delta,
                   task.seed)
    r0 = mission.reference.sample(0.0)
    x0 = np.array([0.0, 0.0, mission.vehicle.takeoff_altitude, float(r0.eta[3]), 0, 0, 0, 0])
    gust = float(p.get("gust", 0.0))
    mismatch = float(p.get("mismatch", 0.0))
    res = simulate(
        link, mission.reference, None, x0, mission.plan.track_duration_s, delta,
        obstacles=mission.obstacles, wind=[float(a) for a in p.get("wind", (0, 0, 0))],
        gust=GustModel(sigma=gust, tau_s=GUST_TAU_S) if gust > 0 else None,
        mismatch=(1.0 + mismatch) if mismatch else None, seed=task.seed,
    )
    m = res.metrics()
    breach = res.diverge_reason if res.diverged else _first_breach(res, mission)
    result = "aborted" if breach else "completed"
    over = []
    if m["u_max_violations"]:
        over.append(f"{m['u_max_violations']} setpoints above u_max")
    for ob, c in zip(mission.obstacles, m["min_clearance_m"], strict=True):
        if c < 0:
            over.append(f"obstacle {ob.name} penetrated ({c:.2f} m)")
    within = not breach and not over
    reason = breach or ("mission flown" if within else
                        "mission flown, but outside its limits: " + "; ".join(over))
    budget_ms = 1000.0 * delta if cfg.deadline_s is None else 1000.0 * cfg.deadline_s
    missed = int(np.count_nonzero(res.solve_ms > budget_ms))
    row: dict[str, Any] = {k: m.get(k) for k in SUMMARY_KEYS if k in m}
    row.update(
        result=result, reason=reason, within_limits=within,
        duration_s=float(res.t[-1] - res.t[0]) if len(res.t) else 0.0,
        missed_periods=None, missed_deadlines=missed, steps=len(res.t),
        sim_delay_steps=delay, lost_states=link.lost_states, lost_setpoints=link.lost_setpoints,
    )
    _write_sim_dir(Path(task.run_dir), task, res, row)
    return row


def _write_sim_dir(d: Path, task: TrialTask, res: Any, row: dict[str, Any]) -> None:
    d.mkdir(parents=True, exist_ok=True)
    (d / "mission.toml").write_text(task.mission_text, encoding="utf-8")
    (d / "params.json").write_text(
        json.dumps({"trial_id": task.trial_id, "seed": task.seed, "params": task.params},
                   indent=2) + "\n", encoding="utf-8")
    (d / "summary.json").write_text(json.dumps(
        {k: _finite(v) for k, v in row.items()}, indent=2) + "\n", encoding="utf-8")
    names = ["x", "y", "z", "psi", "u", "v", "w", "r"]
    cols = (["t"] + names + [f"ref_{n}" for n in names]
            + ["u_x", "u_y", "u_z", "u_psi", "pos_err_m", "solve_ms", "fallback"])
    data = np.column_stack([res.t, res.x, res.x_ref, res.u, res.pos_err, res.solve_ms,
                            res.fallback.astype(float)])
    np.savetxt(d / "trace.csv", data, delimiter=",", header=",".join(cols), comments="",
               fmt="%.6g")


# --------------------------------------------------------------------------------- mock mode


def _die_with_parent() -> None:  # pragma: no cover - runs in the child before exec
    """Linux: the child gets SIGKILL when the worker that started it dies (ray.cancel)."""
    with contextlib.suppress(Exception):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


def _flight_clearance(state_csv: Path, obstacles: list[Any]) -> list[float] | None:
    """Per obstacle: least true clearance (m) over the mock's whole state log."""
    if not obstacles or not state_csv.exists():
        return None
    pts: list[list[float]] = []
    with open(state_csv, newline="", encoding="utf-8") as fh:
        for rec in csv.DictReader(fh):
            with contextlib.suppress(KeyError, ValueError, TypeError):
                pts.append([float(rec["x"]), float(rec["y"]), float(rec["z"])])
    if not pts:
        return None
    arr = np.asarray(pts)
    return [float(np.min(ob.clearance(arr))) for ob in obstacles]


def run_mock_trial(task: TrialTask) -> dict[str, Any]:
    """A trial in mock mode: ``gcs run`` in a subprocess (own process group, killed with the
    worker), its own timeout 0.9 x ``timeout_s``; the row from its summary.json. A lockstep
    trial is flown in this process instead (:mod:`campaign.lockstep_trial`)."""
    if task.lockstep:
        from campaign.lockstep_trial import run_lockstep_trial  # lazy: it imports this module

        return run_lockstep_trial(task)
    mission_file = _ensure_mission_file(task)
    run_dir = Path(task.run_dir)
    run_dir.parent.mkdir(parents=True, exist_ok=True)
    args = [sys.executable, "-m", "gcs.cli",
            *gcs_run_args(mission_file, task.speed, task.params, task.seed, run_dir,
                          task.lockstep), "--quiet"]
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO_ROOT) + (os.pathsep + env["PYTHONPATH"]
                                          if env.get("PYTHONPATH") else "")
    run_dir.mkdir(parents=True, exist_ok=True)
    with open(run_dir / "gcs_stderr.txt", "wb") as err_fh:
        proc = subprocess.Popen(
            args, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=err_fh, env=env,
            start_new_session=True, preexec_fn=_die_with_parent,
        )
        try:
            code = proc.wait(timeout=0.9 * task.timeout_s)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            return {"status": TrialStatus.TIMEOUT,
                    "error": f"gcs run did not finish within {0.9 * task.timeout_s:.0f} s"}
        finally:
            if proc.poll() is None:  # interrupted (e.g. the task cancelled): take it down
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGKILL)
    tail = (run_dir / "gcs_stderr.txt").read_text(encoding="utf-8", errors="replace")[-500:]
    if code == 2:
        return {"status": TrialStatus.ERRORED,
                "error": "gcs run: invalid mission: " + tail.strip()}
    summary_path = run_dir / "summary.json"
    if not summary_path.exists():
        return {"status": TrialStatus.ERRORED,
                "error": f"gcs run exited {code} without summary.json: {tail.strip()}"}
    s = json.loads(summary_path.read_text(encoding="utf-8"))
    row: dict[str, Any] = {k: s.get(k) for k in SUMMARY_KEYS}
    row["exit_code"] = code
    with contextlib.suppress(MissionError):
        mission = parse_mission(task.mission_text, task.mission_file)
        row["min_clearance_flight_m"] = _flight_clearance(
            run_dir / "mock" / "state.csv", list(mission.obstacles))
    return row
