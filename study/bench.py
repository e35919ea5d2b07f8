"""`gcs bench [--json FILE] [--quick]`: the same NMPC problem solved three ways, side by side.

Scenario: the paper's obstacle case as defined once in ``study.scenario`` (the solver anchors'
problem): 2 m circle about (0, 0, 1.5) m, period 20 s, phase 0, tangent yaw; sphere obstacle
at (2, 0, 1.5) m on the path; start at rest 0.87 m off the reference start; N = 20,
delta = 0.05 s; closed loop over one lap (400 steps) on the model (RK4, 10 sub-steps per
period, ``controller.simulate``).

Solvers, all on the identical OCP (``controller.ocp``: RK4 over delta, cost
delta * sum (|x - x_r|_Q^2 + J_oa + |u|_R^2) + |x_N - x_r,N|_Qf^2, input boxes, constraint (1d)):

* ``ipopt``  - ``NmpcController(solver="ipopt")``: CasADi nlpsol IPOPT, default options,
  warm-started from the shifted previous solution;
* ``do-mpc`` - the same OCP written with do-mpc 5.1 (discrete-time model with the same RK4
  step, same lterm/mterm, same bounds; (1d) as a non-linear constraint on u_k with stage-wise
  parameters g, g'h that are live at k = 0 and inactive (g = 0, rhs = -1) at k > 0), IPOPT
  default options; the time is do-mpc's ``make_step`` wall time; its "fallbacks" count the
  steps where IPOPT did not report success (do-mpc has no fallback; its u is applied, clipped);
* ``fast``   - ``NmpcController(solver="fast")``: real-time iteration, QP solved by the
  size-specialised Riccati interior point solver (``controller.rti_riccati``, default) or, with
  ``--qp-solver hpipm``, by HPIPM; the JSON's ``scenario.qp_solver`` says which.

The NMPC controllers run (1d) as the paper writes it (``constraint_near_obstacles="enforce"``,
``infeasible_constraint="fallback"``), not the product's release / relax defaults, because the
do-mpc formulation enforces (1d) on every step; the defaults only change parameter values
(no structure, same generated code), so the timings hold for them too.

Per-step times are each back-end's solve time (``StepRecord.solve_ms``, do-mpc's make_step);
``step_*`` is everything the runner calls per period: sampling the reference over the horizon
once (passed to ``NmpcController.step`` as ``ref_batch``), the controller step (h(x), the (1d)
row, the solve, the checks, the record) and saturating h. Closed-loop cost: sum over the flown
steps of |x_k - x_r(t_k)|_Q^2 (yaw wrapped) + J_oa(p_k) + |u_k|_R^2, the same for all (not
multiplied by delta).
"""

from __future__ import annotations

import math
import os
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
from rich.console import Console
from rich.table import Table

from controller.frames import wrap_angle
from controller.lyapunov import LbscGains, auxiliary_law, constraint_gradient, saturate
from controller.model_casadi import rk4_casadi
from controller.nmpc import NmpcConfig, NmpcController
from controller.obstacles import obstacle_cost
from controller.ocp import shift_yaw_branch, sigmoid_potential
from controller.simulate import simulate
from study.scenario import (
    OBSTACLE_K,
    OBSTACLE_LAMBDA,
    PAPER_DELTA_S,
    REFERENCE_TEXT,
    START_OFFSET_M,
    paper_model,
    paper_obstacle,
    paper_reference,
    start_state,
)

SOLVERS = ("ipopt", "do-mpc", "fast")
HORIZONS = (10, 20, 40, 80)
QUICK_HORIZONS = (10, 20)
FULL_STEPS = 400
QUICK_STEPS = 40
PLANT_SUBSTEPS = 10
OFFSET = START_OFFSET_M


@dataclass
class Scenario:
    """The fixed benchmark scenario (see the module docstring)."""

    N: int = 20
    steps: int = FULL_STEPS
    delta: float = 0.05
    model: Any = None
    reference: Any = None
    obstacles: tuple = ()
    x0: np.ndarray = field(default_factory=lambda: np.zeros(8))

    @classmethod
    def paper(cls, N: int = 20, steps: int = FULL_STEPS) -> Scenario:
        """The paper's scenario (``study.scenario``) with horizon N over ``steps`` periods."""
        reference = paper_reference()
        return cls(N, steps, PAPER_DELTA_S, paper_model(), reference, (paper_obstacle(),),
                   start_state(reference))


class _Recorder:
    """Wraps a controller: keeps iterations and the wall time of each whole step."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.model = inner.model
        self.iterations: list[int] = []
        self.step_ms: list[float] = []
        self.profiles: list[dict[str, float]] = []
        self._offsets = getattr(inner, "reference_offsets", None)  # NmpcController only

    def reset(self) -> None:
        self.iterations.clear()
        self.step_ms.clear()
        self.profiles.clear()
        if hasattr(self.inner, "reset"):
            self.inner.reset()

    def step(self, x: np.ndarray, t: float, reference: Any) -> Any:
        # what the runner does per period: sample the reference over the horizon once, hand
        # it to the controller (NmpcController's ref_batch), take u and the saturated h
        t0 = time.perf_counter()
        offsets = self._offsets
        if offsets is not None:
            rec = self.inner.step(x, t, reference, ref_batch=reference.sample_many(t + offsets))
        else:
            rec = self.inner.step(x, t, reference)
        if getattr(rec, "h", None) is not None:
            np.clip(rec.h, -self.model.u_max, self.model.u_max)
        self.step_ms.append((time.perf_counter() - t0) * 1e3)
        self.iterations.append(int(getattr(rec, "iterations", 0)))
        last = getattr(self.inner, "last_solve", None)
        if last is not None and last.profile:
            self.profiles.append({**last.profile, "solve_ms": rec.solve_ms,
                                  "step_ms": self.step_ms[-1]})
        return rec


@dataclass
class _DoMpcRecord:
    u: np.ndarray
    solve_ms: float
    iterations: int
    fallback: bool
    status: str
    fallback_reason: str = ""


class DoMpcController:
    """The benchmark OCP written with do-mpc (discrete-time model = the same RK4 step)."""

    def __init__(self, scenario: Scenario, N: int) -> None:
        import do_mpc  # lazy: do-mpc is an optional extra (bench), needed by this solver only

        cfg = NmpcConfig(N=N)
        self.cfg, self.model, self.N = cfg, scenario.model, N
        self.gains = LbscGains()
        m = do_mpc.model.Model("discrete", "SX")
        x = m.set_variable("_x", "x", shape=(8, 1))
        u = m.set_variable("_u", "u", shape=(4, 1))
        xr = m.set_variable("_tvp", "xr", shape=(8, 1))
        g = m.set_variable("_tvp", "g", shape=(4, 1))
        rhs = m.set_variable("_tvp", "rhs")
        m.set_rhs("x", rk4_casadi(x, u, cfg.delta, scenario.model.S, scenario.model.F,
                                  cfg.rk4_substeps))
        m.setup()
        mpc = do_mpc.controller.MPC(m)
        mpc.settings.n_horizon = N
        mpc.settings.t_step = cfg.delta
        mpc.settings.n_robust = 0
        mpc.settings.store_full_solution = False
        mpc.settings.nlpsol_opts = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": 0}
        e = x - xr
        oa = 0
        for ob in scenario.obstacles:
            zmask = 0.0 if ob.shape == "cylinder" else 1.0
            slot = ca.DM([*ob.center, ob.safety_radius, cfg.obstacle_lambda, zmask])
            oa += sigmoid_potential(x[0:3], slot, cfg.obstacle_k)
        Q, R, Qf = (ca.DM(np.diag(v)) for v in (cfg.Q, cfg.R, cfg.Q_terminal))
        mpc.set_objective(
            lterm=cfg.delta * (ca.bilin(Q, e, e) + oa + ca.bilin(R, u, u)),
            mterm=ca.bilin(Qf, e, e),
        )
        mpc.set_rterm(u=np.zeros(4))
        u_max = scenario.model.u_max
        mpc.bounds["lower", "_u", "u"] = -u_max
        mpc.bounds["upper", "_u", "u"] = u_max
        mpc.set_nl_cons("stability", rhs - ca.dot(g, u), ub=0.0)  # g'u >= g'h
        self._tvp = mpc.get_tvp_template()
        mpc.set_tvp_fun(lambda t_now: self._tvp)
        mpc.setup()
        self.mpc = mpc
        self._first = True

    def reset(self) -> None:
        self._first = True

    def step(self, x: np.ndarray, t: float, reference: Any) -> _DoMpcRecord:
        cfg, N = self.cfg, self.N
        batch = reference.sample_many(t + cfg.delta * np.arange(N + 1))
        x_ref = shift_yaw_branch(batch.states(), x[3])
        h = auxiliary_law(x, batch[0], self.model, cfg.gains)
        g = constraint_gradient(x, batch[0], self.model, cfg.gains)
        for k in range(N + 1):
            self._tvp["_tvp", k, "xr"] = x_ref[k]
            self._tvp["_tvp", k, "g"] = g if k == 0 else np.zeros(4)
            self._tvp["_tvp", k, "rhs"] = float(g @ h) if k == 0 else -1.0
        if self._first:
            self.mpc.x0 = x
            self.mpc.u0 = saturate(h, self.model.u_max)
            self.mpc.set_initial_guess()
            self._first = False
        t0 = time.perf_counter()
        u = np.asarray(self.mpc.make_step(x.reshape(8, 1))).ravel()
        dt = (time.perf_counter() - t0) * 1e3
        stats = self.mpc.solver_stats
        ok = bool(stats.get("success", False))
        u = np.clip(u, -self.model.u_max, self.model.u_max)
        return _DoMpcRecord(u, dt, int(stats.get("iter_count", 0)), not ok,
                            str(stats.get("return_status", "")),
                            "" if ok else str(stats.get("return_status", "")))


def make_controller(name: str, scenario: Scenario, N: int, qp_solver: str = "riccati") -> Any:
    """A controller for one of SOLVERS on the scenario (``qp_solver``: the fast path's)."""
    if name == "do-mpc":
        return DoMpcController(scenario, N)
    # (1d) as the paper writes it (enforced every step, fallback when infeasible): the form
    # do-mpc solves too, so all three solve the identical OCP
    cfg = NmpcConfig(N=N, solver=name, constraint_near_obstacles="enforce",
                     infeasible_constraint="fallback", qp_solver=qp_solver)
    return NmpcController(scenario.model, cfg, scenario.obstacles)


def closed_loop_cost(res: Any, scenario: Scenario) -> float:
    """sum_k |x_k - x_r,k|_Q^2 (yaw wrapped) + J_oa(p_k) + |u_k|_R^2 over the flown loop."""
    cfg = NmpcConfig()
    e = res.x - res.x_ref
    e[:, 3] = wrap_angle(e[:, 3])
    total = float(np.sum(e**2 * np.array(cfg.Q)) + np.sum(res.u**2 * np.array(cfg.R)))
    for p in res.x[:, 0:3]:
        total += obstacle_cost(p, list(scenario.obstacles), cfg.obstacle_lambda, cfg.obstacle_k)
    return total


def _pct(a: np.ndarray, q: float) -> float:
    return float(np.percentile(a, q)) if a.size else float("nan")


def run_one(name: str, scenario: Scenario, N: int, progress=None,
            qp_solver: str = "riccati") -> dict[str, Any]:
    """Fly the scenario with one solver; the statistics as a JSON-able dict."""
    t_build = time.perf_counter()
    ctrl = _Recorder(make_controller(name, scenario, N, qp_solver))
    build_s = time.perf_counter() - t_build
    res = simulate(
        ctrl, scenario.reference, None, scenario.x0, scenario.steps * scenario.delta,
        scenario.delta, obstacles=scenario.obstacles, substeps=PLANT_SUBSTEPS, progress=progress,
    )
    solve = np.asarray(res.solve_ms, dtype=float)
    step = np.asarray(ctrl.step_ms, dtype=float)
    return {
        "N": N,
        "steps": int(len(res.t)),
        "min_ms": float(np.min(solve)),
        "median_ms": float(np.median(solve)),
        "p90_ms": _pct(solve, 90),
        "p99_ms": _pct(solve, 99),
        "max_ms": float(np.max(solve)),
        "step_median_ms": float(np.median(step)),
        "step_p90_ms": _pct(step, 90),
        "step_p99_ms": _pct(step, 99),
        "mean_iters": float(np.mean(ctrl.iterations)),
        "closed_loop_cost": closed_loop_cost(res, scenario),
        "rmse": float(res.rmse_m),
        "min_clearance_m": float(min(res.min_clearance_m)),
        "max_abs_u": float(np.max(res.max_abs_u)),
        "u_max_violations": int(res.u_max_violations),
        "fallbacks": int(res.fallbacks),
        "diverged": bool(res.diverged),
        "build_s": build_s,
        "profile_median_ms": _profile(ctrl.profiles),
        "backend": _backend(ctrl.inner),
    }


def _backend(ctrl: Any) -> dict[str, Any]:
    """What solved: ``controller.solvers.BackendInfo`` as a dict for the station's NMPC
    (name, cached library, cache dir, warning); do-mpc names its own NLP solver."""
    info = getattr(ctrl, "backend_info", None)
    if info is None:
        return {"name": "do-mpc (IPOPT)", "library": None, "cache_dir": None, "warning": ""}
    return info.as_dict()


def _profile(profiles: list[dict[str, float]]) -> dict[str, float] | None:
    """Medians of where the fast path's step time goes (C timers inside the native driver):
    QP-data evaluation (generated code), loading HPIPM, the HPIPM solve, the cost, the
    ctypes call + result copy, and the controller's Python work around the solve."""
    if not profiles:
        return None
    keys = ("qp_data_ms", "qp_load_ms", "qp_solve_ms", "cost_ms", "solve_ms", "step_ms")
    med = {k: float(np.median([p[k] for p in profiles])) for k in keys}
    inside = med["qp_data_ms"] + med["qp_load_ms"] + med["qp_solve_ms"] + med["cost_ms"]
    med["call_overhead_ms"] = med["solve_ms"] - inside
    med["python_around_solve_ms"] = med["step_ms"] - med["solve_ms"]
    return med


def machine_info() -> dict[str, Any]:
    """CPU model, cores, Python, CasADi (and do-mpc, numpy) versions."""
    cpu = platform.processor() or "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    info: dict[str, Any] = {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "casadi": ca.__version__,
        "numpy": np.__version__,
        "platform": platform.platform(),
        "load_avg_1min": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
    }
    try:
        import do_mpc  # lazy: do-mpc is an optional extra (bench); absent, its version is None

        info["do_mpc"] = do_mpc.__version__
    except Exception:  # noqa: BLE001 - optional extra
        info["do_mpc"] = None
    return info


def run_bench(quick: bool = False, progress_factory=None,
              qp_solver: str = "riccati") -> dict[str, Any]:
    """The whole benchmark as a dict (see the module docstring for the JSON layout);
    ``qp_solver`` is the fast path's QP solver (``controller.solvers.QP_SOLVERS``)."""
    steps = QUICK_STEPS if quick else FULL_STEPS
    horizons = QUICK_HORIZONS if quick else HORIZONS
    scenario = Scenario.paper(N=20, steps=steps)
    ob = scenario.obstacles[0]
    runs = [(name, 20) for name in SOLVERS] + [("fast", n) for n in horizons if n != 20]
    out: dict[str, Any] = {
        "scenario": {
            "N": 20, "delta": scenario.delta, "steps": steps, "offset_m": list(OFFSET),
            "reference": REFERENCE_TEXT,
            "obstacle": (f"sphere c={tuple(ob.center)} r={ob.radius} r_s={ob.safety_radius}, "
                         f"lambda={OBSTACLE_LAMBDA:g}, k={OBSTACLE_K:g}"),
            "plant": f"model, RK4 {PLANT_SUBSTEPS} sub-steps per period",
            "qp_solver": qp_solver,
        },
        "solvers": {},
        "horizon_scaling": {"fast": {}},
    }
    fast_by_n: dict[int, dict[str, Any]] = {}
    for name, N in runs:
        cb = progress_factory(f"{name} N={N}", steps) if progress_factory else None
        stats = run_one(name, scenario if N == 20 else Scenario.paper(N=N, steps=steps), N, cb,
                        qp_solver)
        if N == 20:
            out["solvers"][name] = stats
        if name == "fast":
            fast_by_n[N] = stats
    for N in horizons:
        out["horizon_scaling"]["fast"][str(N)] = fast_by_n[N]["median_ms"]
    out["horizon_scaling"]["fast_step_median_ms"] = {
        str(N): fast_by_n[N]["step_median_ms"] for N in horizons
    }
    out["horizon_scaling"]["fast_p99_ms"] = {str(N): fast_by_n[N]["p99_ms"] for N in horizons}
    out["horizon_scaling"]["fast_step_p99_ms"] = {
        str(N): fast_by_n[N]["step_p99_ms"] for N in horizons
    }
    s = out["solvers"]
    out["speedup_median"] = {
        "fast_vs_ipopt": s["ipopt"]["median_ms"] / s["fast"]["median_ms"],
        "fast_vs_do_mpc": s["do-mpc"]["median_ms"] / s["fast"]["median_ms"],
    }
    out["machine"] = machine_info()
    return out


def _fmt(v: Any, digits: int = 3) -> str:
    return f"{v:.{digits}f}" if isinstance(v, float) else str(v)


def render(result: dict[str, Any]) -> None:
    """Rich tables of a run_bench result to stdout."""
    console = Console()
    steps = result["scenario"]["steps"]
    timing = Table(title=f"Per-step solve time (ms), paper obstacle scenario, N=20, {steps} steps")
    for col in ("solver", "min", "median", "p90", "p99", "max", "step median", "step p99",
                "iters"):
        timing.add_column(col, justify="right")
    for name, st in result["solvers"].items():
        timing.add_row(name, *(_fmt(st[k]) for k in ("min_ms", "median_ms", "p90_ms", "p99_ms",
                                                      "max_ms", "step_median_ms",
                                                      "step_p99_ms")),
                       _fmt(st["mean_iters"], 1))
    console.print(timing)
    for name, st in result["solvers"].items():
        be = st.get("backend")
        if be:
            where = f"cached in {be['library']}" if be["library"] else "nothing compiled"
            console.print(f"{name}: {be['name']}, {where}", markup=False, highlight=False,
                          soft_wrap=True)
            if be["warning"]:
                console.print(f"WARNING: {be['warning']}", style="yellow", markup=False,
                              soft_wrap=True)
    ip = result["solvers"]["ipopt"]
    quality = Table(title="Closed loop (dcost, dRMSE: relative to ipopt; clearance to the "
                          "physical surface)")
    for col in ("solver", "cost", "dcost", "RMSE m", "dRMSE", "clearance m", "max |u|",
                "fallbacks", "steps"):
        quality.add_column(col, justify="right")
    for name, st in result["solvers"].items():
        dc = (st["closed_loop_cost"] / ip["closed_loop_cost"] - 1) * 100
        dr = (st["rmse"] / ip["rmse"] - 1) * 100
        quality.add_row(name, _fmt(st["closed_loop_cost"], 1), f"{dc:+.2f}%", _fmt(st["rmse"]),
                        f"{dr:+.2f}%", _fmt(st["min_clearance_m"]), _fmt(st["max_abs_u"], 4),
                        str(st["fallbacks"]), str(st["steps"]))
    console.print(quality)
    sp = result["speedup_median"]
    console.print(f"speed-up of medians: fast vs ipopt {sp['fast_vs_ipopt']:.1f}x, "
                  f"fast vs do-mpc {sp['fast_vs_do_mpc']:.1f}x")
    hs = Table(title="fast path, horizon scaling")
    for col in ("N", "median solve ms", "p99 solve", "median step ms", "p99 step", "solve / N"):
        hs.add_column(col, justify="right")
    hsc = result["horizon_scaling"]
    for n, ms in hsc["fast"].items():
        hs.add_row(n, f"{ms:.3f}", f"{hsc['fast_p99_ms'][n]:.3f}",
                   f"{hsc['fast_step_median_ms'][n]:.3f}", f"{hsc['fast_step_p99_ms'][n]:.3f}",
                   f"{ms / int(n) * 1e3:.1f} us")
    console.print(hs)
    prof = result["solvers"]["fast"].get("profile_median_ms")
    if prof:
        pt = Table(title="fast path N=20: where a step's time goes (medians, ms)")
        qp = result["scenario"].get("qp_solver", "riccati")
        for col in ("QP data (C)", f"{qp} load", f"{qp} solve", "cost", "call", "Python"):
            pt.add_column(col, justify="right")
        pt.add_row(*(f"{prof[k]:.3f}" for k in ("qp_data_ms", "qp_load_ms", "qp_solve_ms",
                                               "cost_ms", "call_overhead_ms",
                                               "python_around_solve_ms")))
        console.print(pt)
    mach = result["machine"]
    console.print(f"machine: {mach['cpu']}, {mach['cores']} cores, Python {mach['python']}, "
                  f"CasADi {mach['casadi']}, do-mpc {mach.get('do_mpc')}, "
                  f"1-min load {mach.get('load_avg_1min')}")


def _finite_tree(obj: Any) -> bool:
    if isinstance(obj, dict):
        return all(_finite_tree(v) for v in obj.values())
    if isinstance(obj, list | tuple):
        return all(_finite_tree(v) for v in obj)
    if isinstance(obj, float):
        return math.isfinite(obj)
    return True


