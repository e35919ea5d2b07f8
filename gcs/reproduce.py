"""`gcs reproduce [--out DIR] [--quick] [--solver ipopt|fast]`: the seed paper's study, offline.

Every run is a closed loop of ``controller.simulate`` (plant = the controller's model, no
wind, except in the robustness case) with the paper's model S = diag(-2, -2, -3, -5),
F = diag(2, 2, 3, 5) (1/s), u_max = 1 (m/s, m/s, m/s, rad/s), LBSC gains
alpha1 = alpha2 = 1, delta = 0.05 s.

Cases
-----
* ``obstacle``: 2 m circle about (0, 0, 1.5) at 1.5 m altitude, period 20 s, CCW, tangent
  yaw, starting at (0, -2, 1.5) (phase -pi/2), sphere obstacle (radius 0.3 m, r_s 0.8 m) at
  (2, 0, 1.5) on the path (reached at t = 5 s); lambda 50, k 5; start 0.87 m off the reference
  (offset (-0.5, -0.5, -0.5) m, at rest, reference heading); N = 20. Flown by ``lbsc``
  (saturate(h)), ``nmpc`` (no stability constraint) and ``lmpc`` (with constraint (1d)).
* ``short_horizon``: the same circle without the obstacle, start 3.67 m off (offset
  (-2.5, -2.5, -1.0) m) with a 2.5 rad yaw error, N = 3, 5, 10, paper weights
  (Q = diag(10, 10, 10, 1, 1, 1, 1, 1), R = 0.1 I, Q_terminal = Q).
* ``short_horizon_myopic``: as ``short_horizon`` with R = 10 I and no terminal cost.
* ``short_horizon_velocity``: as ``short_horizon`` with velocity weights 10 (Q =
  diag(10, 10, 10, 1, 10, 10, 10, 10)) and no terminal cost.
* ``robustness``: the obstacle case's circle and start without the obstacle, under a constant
  wind (0.3, 0.2, 0) m/s ENU plus seeded OU gusts (sigma (0.3, 0.3, 0.1) m/s, tau 1 s) and a
  plant whose S and F are 0.7x the model's (slower velocity loops); N = 20.

The two variants are there because with the paper's weights the unconstrained NMPC converges
at every horizon tried; the variants are the settings in which it does not (see results.md).

``lmpc`` rows are the paper's formulation of (1d): enforced at every step, and the certified
fallback saturate(h(x)) when it has no solution inside the input box
(``NmpcConfig(constraint_near_obstacles="enforce", infeasible_constraint="fallback")``).
The product's default handling (``"release"``: (1d) dropped while the obstacle term is active;
``"relax"``: right-hand side lowered to ``relax_fraction`` of the best decrease the box allows
when (1d) is infeasible; see ``controller.nmpc``) is flown as extra ``lmpc`` rows in variant
cases named ``<case>_release`` (obstacle) and ``<case>_relax`` (short horizons): same
scenario, row field ``variant`` = ``"default"`` (``"paper"`` on the paper rows, None for lbsc /
nmpc). Their figures draw the base case's runs too. The robustness case gets no variant:
(1d) is never infeasible there and it has no obstacle, so the default is the paper's
formulation.

Outputs in DIR: ``results.json`` (``{"solver", "quick", "settings", "theorem1", "rows"}``),
``results.md`` (table + discussion) and PNG figures per case: ``<case>_topdown.png``,
``<case>_errors.png``, ``<case>_lyapunov.png``, ``<case>_inputs.png``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import typer

#: Paper model and loop settings.
STUDY_S = (-2.0, -2.0, -3.0, -5.0)
STUDY_F = (2.0, 2.0, 3.0, 5.0)
STUDY_U_MAX = 1.0
STUDY_DELTA = 0.05
STUDY_GAINS = (1.0, 1.0)
PAPER_Q = (10.0, 10.0, 10.0, 1.0, 1.0, 1.0, 1.0, 1.0)
PAPER_R = (0.1, 0.1, 0.1, 0.1)
#: A run "performs badly" in the discussion if its final error exceeds this (m).
BAD_FINAL_ERR_M = 0.5
CONTROLLER_ORDER = ("lbsc", "nmpc", "lmpc")
COLORS = {"lbsc": "tab:green", "nmpc": "tab:orange", "lmpc": "tab:blue"}
#: Colour of the product-default lmpc (release + relax) in the figures.
DEFAULT_VARIANT_COLOR = "tab:purple"
#: (1d) handling per lmpc variant (NmpcConfig keywords).
VARIANTS = {
    "paper": {"constraint_near_obstacles": "enforce", "infeasible_constraint": "fallback"},
    "default": {"constraint_near_obstacles": "release", "infeasible_constraint": "relax"},
}


@dataclass(frozen=True)
class Run:
    """One closed loop: controller kind (lbsc|nmpc|lmpc), horizon N (None for lbsc) and, for
    lmpc, the (1d) handling (a key of VARIANTS)."""

    controller: str
    horizon: int | None
    variant: str = "paper"


@dataclass
class Case:
    """A scenario: reference, start state x0 (8,), obstacles, duration (s), runs, and the NMPC
    weight overrides (Q, R, Q_terminal) for this case."""

    name: str
    title: str
    reference: Any  # controller.reference.Reference
    x0: np.ndarray
    obstacles: tuple[Any, ...]
    duration_s: float
    runs: tuple[Run, ...]
    weights: dict[str, tuple[float, ...]] = field(default_factory=dict)
    weights_label: str = "paper weights"
    wind: tuple[float, float, float] | None = None
    gust: Any = None  # controller.simulate.GustModel
    mismatch: float | None = None
    seed: int = 0
    base: str | None = None  # a variant case: the case it repeats (its runs are drawn too)


def variant_case(case: Case, suffix: str) -> Case:
    """``case`` flown by the product-default lmpc only (rows named ``<case>_<suffix>``)."""
    import dataclasses

    runs = tuple(Run("lmpc", r.horizon, "default") for r in case.runs if r.controller == "lmpc")
    return dataclasses.replace(
        case, name=f"{case.name}_{suffix}", runs=runs, base=case.name,
        title=f"{case.title}; lmpc with the default (1d) handling (release near obstacles, "
        "relax when infeasible)",
    )


def study_model():
    from controller.model import QuadModel

    return QuadModel(S=np.diag(STUDY_S), F=np.diag(STUDY_F), u_max=STUDY_U_MAX)


def study_gains():
    from controller.lyapunov import LbscGains

    return LbscGains(*STUDY_GAINS)


def build_cases(quick: bool = False) -> list[Case]:
    """The study's cases (``quick``: a shorter obstacle pass and one short-horizon variant with
    N = 3 only, for the test)."""
    from controller.obstacles import Obstacle
    from controller.simulate import GustModel
    from controller.trajectories import Circle, Trajectory, YawTangent

    circle = Trajectory(Circle((0.0, 0.0, 1.5), 2.0, 20.0, phase=-math.pi / 2), YawTangent())
    r0 = circle.sample(0.0)
    x0_obstacle = np.r_[r0.eta + np.array([-0.5, -0.5, -0.5, 0.0]), np.zeros(4)]
    x0_far = np.r_[r0.eta + np.array([-2.5, -2.5, -1.0, 2.5]), np.zeros(4)]
    sphere = Obstacle((2.0, 0.0, 1.5), 0.3, 0.8, name="sphere")
    horizons = (3,) if quick else (3, 5, 10)

    def sh_runs() -> tuple[Run, ...]:
        runs = [Run("lbsc", None)]
        for n in horizons:
            runs += [Run("nmpc", n), Run("lmpc", n)]
        return tuple(runs)

    no_terminal = (0.0,) * 8
    cases = [
        Case(
            "obstacle", "Circle through a sphere obstacle (N = 20)", circle, x0_obstacle,
            (sphere,), 7.0 if quick else 20.0,
            (Run("lbsc", None), Run("nmpc", 20), Run("lmpc", 20)),
        ),
        Case(
            "short_horizon", "Far start, short horizons, paper weights", circle, x0_far, (),
            4.0 if quick else 20.0, sh_runs(),
        ),
        Case(
            "short_horizon_myopic", "Far start, short horizons, R = 10 I, no terminal cost",
            circle, x0_far, (), 4.0 if quick else 20.0, sh_runs(),
            {"R": (10.0,) * 4, "Q_terminal": no_terminal}, "R = 10 I, Q_terminal = 0",
        ),
        Case(
            "short_horizon_velocity",
            "Far start, short horizons, velocity weights 10, no terminal cost",
            circle, x0_far, (), 4.0 if quick else 20.0, sh_runs(),
            {"Q": (10.0, 10.0, 10.0, 1.0, 10.0, 10.0, 10.0, 10.0), "Q_terminal": no_terminal},
            "Q_v = 10, Q_terminal = 0",
        ),
    ]
    cases.append(
        Case(
            "robustness",
            "Circle under wind, gusts and a slower vehicle than modelled (N = 20)",
            circle, x0_obstacle, (), 20.0,
            (Run("lbsc", None), Run("nmpc", 20), Run("lmpc", 20)),
            wind=(0.3, 0.2, 0.0), gust=GustModel(sigma=(0.3, 0.3, 0.1), tau_s=1.0),
            mismatch=0.7, seed=1,
        )
    )
    if quick:
        cases = [c for c in cases if c.name in ("obstacle", "short_horizon_myopic")]
    out: list[Case] = []
    for c in cases:  # each variant right after its base case
        out.append(c)
        if c.name != "robustness":
            out.append(variant_case(c, "release" if c.obstacles else "relax"))
    return out


def make_controller(run: Run, case: Case, model: Any, solver: str) -> Any:
    """LbscController or NmpcController for ``run`` in ``case``."""
    from controller.lbsc import LbscController

    gains = study_gains()
    if run.controller == "lbsc":
        return LbscController(model, gains, horizon_steps=1, delta=STUDY_DELTA)
    from controller.nmpc import NmpcConfig, NmpcController

    if run.controller not in ("nmpc", "lmpc") or run.horizon is None:
        raise ValueError(f"unknown run {run!r}: controller must be lbsc, nmpc or lmpc")
    if run.variant not in VARIANTS:
        raise ValueError(f"unknown (1d) variant {run.variant!r}: one of {tuple(VARIANTS)}")
    cfg = NmpcConfig(
        N=run.horizon, delta=STUDY_DELTA, gains=gains, obstacle_lambda=50.0, obstacle_k=5.0,
        stability_constraint=run.controller == "lmpc", obstacle_cost=bool(case.obstacles),
        solver=solver, max_obstacles=max(1, len(case.obstacles)), **case.weights,
        **VARIANTS[run.variant],
    )
    return NmpcController(model, cfg, case.obstacles)


class RecordingController:
    """Forwards ``step`` to a controller and keeps each record's ``constraint`` field (what the
    step imposed of (1d): enforced | released | relaxed | off)."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.model = inner.model
        self.constraints: list[str] = []

    def reset(self) -> None:
        self.constraints.clear()
        if hasattr(self.inner, "reset"):
            self.inner.reset()

    def step(self, x: np.ndarray, t: float, reference: Any) -> Any:
        rec = self.inner.step(x, t, reference)
        self.constraints.append(str(getattr(rec, "constraint", "off")))
        return rec


# ----------------------------------------------------------------------------- per-run numbers


def _finite_or_none(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, list):
        return [_finite_or_none(a) for a in v]
    return v


def constraint_stats(res: Any, reference: Any, model: Any, controller: str) -> dict[str, Any]:
    """Per run, from the flown states and inputs: steps where (1d) cannot be met inside
    |u| <= u_max (max over the box of g'u, sum |g_i| u_max_i, is below g'h); steps where the
    flown u_0 violates (1d) (g'(u_0 - h) < -tol); for ``lmpc`` the steps where it is active
    (|g'(u_0 - h)| <= tol); steps after which V grew; and the largest rise of V above its
    running minimum as a fraction of V(t_0) (0 = V never rose)."""
    from controller.lyapunov import auxiliary_law, constraint_gradient

    gains = study_gains()
    batch = reference.sample_many(res.t)
    infeasible = violated = active = fallback_infeasible = 0
    for k in range(len(res.t)):
        ref_k = batch[k]
        g = constraint_gradient(res.x[k], ref_k, model, gains)
        h = auxiliary_law(res.x[k], ref_k, model, gains)
        box_max = float(np.abs(g) @ model.u_max)
        tol = 1e-6 * max(1.0, box_max)
        margin = float(g @ (res.u[k] - h))
        if box_max < float(g @ h) - tol:
            infeasible += 1
            fallback_infeasible += int(bool(res.fallback[k]))
        if margin < -tol:
            violated += 1
        elif abs(margin) <= tol:
            active += 1
    V = res.V
    dv = np.diff(V)
    v_up = int(np.count_nonzero(dv > 1e-9 * np.maximum(1.0, V[:-1])))
    run_min = np.minimum.accumulate(V)
    if len(V) and V[0] > 0:
        i = int(np.argmax(V - run_min))
        rise, rise_from, rise_to = float((V[i] - run_min[i]) / V[0]), float(run_min[i]), float(V[i])
    else:
        rise = rise_from = rise_to = float("nan")
    return {
        "infeasible_1d_steps": infeasible,
        "fallbacks_on_infeasible_1d": fallback_infeasible,
        "violated_1d_steps": violated,
        "active_1d_steps": active if controller == "lmpc" else None,
        "v_increase_steps": v_up,
        "v_initial": float(V[0]) if len(V) else float("nan"),
        "v_rise": rise,
        "v_rise_from": rise_from,
        "v_rise_to": rise_to,
    }


def make_row(case: Case, run: Run, res: Any, solver: str, model: Any,
             constraints: list[str] | None = None) -> dict[str, Any]:
    """One results.json row (required keys first, then extra diagnostics). ``constraints``:
    the per-step (1d) mode the controller reported (see ``RecordingController``)."""
    m = res.metrics()
    row: dict[str, Any] = {"case": case.name, "controller": run.controller, "horizon": run.horizon}
    row.update(m)
    reasons = sorted({r for r in res.fallback_reason if r})
    modes = constraints or []
    row.update(
        {
            "variant": run.variant if run.controller == "lmpc" else None,
            "released_1d_steps": modes.count("released") if run.controller == "lmpc" else None,
            "relaxed_1d_steps": modes.count("relaxed") if run.controller == "lmpc" else None,
            "solver": None if run.controller == "lbsc" else solver,
            "weights": case.weights_label,
            "duration_s": float(len(res.t) * STUDY_DELTA),
            "steps": int(len(res.t)),
            "diverge_reason": res.diverge_reason,
            "min_center_distance_m": [
                float(c + ob.radius)
                for c, ob in zip(m["min_clearance_m"], case.obstacles, strict=True)
            ],
            "entered_safety_radius": [
                bool(c + ob.radius < ob.safety_radius)
                for c, ob in zip(m["min_clearance_m"], case.obstacles, strict=True)
            ],
            "fallback_reasons": reasons,
            "input_variation": float(np.mean(np.sum(np.abs(np.diff(res.u, axis=0)), axis=1)))
            if len(res.u) > 1 else 0.0,
            **constraint_stats(res, case.reference, model, run.controller),
        }
    )
    return {k: _finite_or_none(v) for k, v in row.items()}


def theorem_report(case: Case, model: Any) -> dict[str, Any]:
    """Theorem 1 (condition (2)) at the case's start state and, for comparison, at zero error."""
    from controller.theorem import theorem1_check

    gains = study_gains()
    ref0 = case.reference.sample(0.0)
    bounds = case.reference.bounds(0.0, case.duration_s)
    at_x0 = theorem1_check(model, gains, bounds, case.x0, ref0)
    at_ref = theorem1_check(model, gains, bounds, ref0.state, ref0)
    return {
        "lhs": at_x0.lhs,
        "u_max": at_x0.u_max,
        "margin": at_x0.margin,
        "satisfied": at_x0.satisfied,
        "conservative_lhs": at_x0.conservative_lhs,
        "terms": at_x0.terms,
        "zero_error_lhs": at_ref.lhs,
        "zero_error_margin": at_ref.margin,
        "zero_error_satisfied": at_ref.satisfied,
    }


# ----------------------------------------------------------------------------- the study


def _default_1d_settings() -> dict[str, Any]:
    """The product's default (1d) handling (NmpcConfig defaults) as JSON."""
    from controller.nmpc import NmpcConfig

    cfg = NmpcConfig()
    return {
        "constraint_near_obstacles": cfg.constraint_near_obstacles,
        "release_potential": cfg.release_potential,
        "infeasible_constraint": cfg.infeasible_constraint,
        "relax_fraction": cfg.relax_fraction,
    }


def run_study(
    out_dir: Path,
    quick: bool = False,
    solver: str = "ipopt",
    on_run_start: Callable[[str, int], None] | None = None,
    on_step: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """Run every case, write results.json, results.md and the figures into ``out_dir``;
    return the JSON payload. ``on_run_start(label, n_steps)`` and ``on_step(k, n)`` drive a
    progress display."""
    from controller.simulate import simulate

    if solver not in ("ipopt", "fast"):
        raise ValueError(f"solver must be 'ipopt' or 'fast', got {solver!r}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    model = study_model()
    cases = build_cases(quick)
    rows: list[dict[str, Any]] = []
    sims: dict[str, list[tuple[Run, Any]]] = {}
    for case in cases:
        sims[case.name] = []
        for run in case.runs:
            label = f"{case.name}: {run.controller}" + (
                f" N={run.horizon}" if run.horizon else ""
            )
            n_steps = int(round(case.duration_s / STUDY_DELTA))
            if on_run_start is not None:
                on_run_start(label, n_steps)
            ctrl = RecordingController(make_controller(run, case, model, solver))
            res = simulate(
                ctrl, case.reference, None, case.x0, case.duration_s, STUDY_DELTA,
                obstacles=case.obstacles, wind=case.wind, gust=case.gust,
                mismatch=case.mismatch, seed=case.seed, progress=on_step,
            )
            sims[case.name].append((run, res))
            rows.append(make_row(case, run, res, solver, model, ctrl.constraints))
    theorem = {case.name: theorem_report(case, model) for case in cases if case.base is None}
    payload = {
        "solver": solver,
        "quick": quick,
        "settings": {
            "S": list(STUDY_S),
            "F": list(STUDY_F),
            "u_max": STUDY_U_MAX,
            "delta_s": STUDY_DELTA,
            "alpha1": STUDY_GAINS[0],
            "alpha2": STUDY_GAINS[1],
            "Q": list(PAPER_Q),
            "R": list(PAPER_R),
            "obstacle_lambda": 50.0,
            "obstacle_k": 5.0,
            "default_1d": _default_1d_settings(),
            "cases": {
                c.name: {
                    "title": c.title,
                    "duration_s": c.duration_s,
                    "x0": [float(v) for v in c.x0],
                    "start_error_m": float(
                        np.linalg.norm(c.reference.sample(0.0).eta[:3] - c.x0[:3])
                    ),
                    "weights": c.weights_label,
                    "wind_enu_m_s": None if c.wind is None else list(c.wind),
                    "gust": None if c.gust is None else {
                        "sigma_m_s": [float(v) for v in c.gust.sigma_vec],
                        "tau_s": c.gust.tau_s, "seed": c.seed,
                    },
                    "plant_mismatch_scale": c.mismatch,
                    "base": c.base,
                    "obstacles": [
                        {"center": list(o.center), "radius": o.radius,
                         "safety_radius": o.safety_radius}
                        for o in c.obstacles
                    ],
                }
                for c in cases
            },
        },
        "theorem1": theorem,
        "rows": rows,
    }
    (out_dir / "results.json").write_text(json.dumps(payload, indent=2, allow_nan=False) + "\n")
    figures = write_figures(out_dir, cases, sims)
    (out_dir / "results.md").write_text(render_markdown(payload, figures))
    return payload


# ----------------------------------------------------------------------------- figures


def _is_default(run: Run) -> bool:
    return run.controller == "lmpc" and run.variant == "default"


def _label(run: Run) -> str:
    return (run.controller + (" default" if _is_default(run) else "")
            + (f" N={run.horizon}" if run.horizon else ""))


def _style(run: Run, horizons: list[int]) -> dict[str, Any]:
    styles = ["-", "--", ":", "-."]
    ls = "-"
    if run.horizon is not None and len(horizons) > 1 and run.horizon in horizons:
        ls = styles[horizons.index(run.horizon) % len(styles)]
    color = DEFAULT_VARIANT_COLOR if _is_default(run) else COLORS[run.controller]
    return {"color": color, "linestyle": ls, "linewidth": 1.3}


def write_figures(out_dir: Path, cases: list[Case], sims: dict[str, list]) -> list[str]:
    """Four PNGs per case (dpi 90); returns their file names."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names: list[str] = []
    for case in cases:
        runs = (list(sims.get(case.base, [])) if case.base else []) + list(sims[case.name])
        horizons = sorted({r.horizon for r, _ in runs if r.horizon is not None})
        t_ref = np.linspace(0.0, case.duration_s, 600)
        ref_p = case.reference.sample_many(t_ref).eta

        # top-down
        fig, ax = plt.subplots(figsize=(5.6, 5.2))
        ax.plot(ref_p[:, 0], ref_p[:, 1], color="k", lw=1.0, ls="--", label="reference")
        for run, res in runs:
            ax.plot(res.x_fine[:, 0], res.x_fine[:, 1], label=_label(run), **_style(run, horizons))
        ax.plot(case.x0[0], case.x0[1], "ko", ms=4, label="start")
        for ob in case.obstacles:
            ax.add_patch(plt.Circle(ob.center[:2], ob.radius, color="tab:red", alpha=0.5,
                                    label=f"obstacle r={ob.radius} m"))
            ax.add_patch(plt.Circle(ob.center[:2], ob.safety_radius, color="tab:red",
                                    fill=False, ls="--", label=f"r_s={ob.safety_radius} m"))
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x east (m)")
        ax.set_ylabel("y north (m)")
        ax.set_title(f"{case.name}: top-down (ENU)", fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="best")
        names.append(_save(fig, out_dir, f"{case.name}_topdown.png"))

        # errors
        fig, (a1, a2) = plt.subplots(2, 1, figsize=(6.4, 4.8), sharex=True)
        for run, res in runs:
            st = _style(run, horizons)
            a1.plot(res.t, res.pos_err, label=_label(run), **st)
            a2.plot(res.t, res.yaw_err, **st)
        if case.obstacles:
            for run, res in runs:
                d = case.obstacles[0].clearance(res.x_fine[:, 0:3])
                i = int(np.argmin(d))
                a1.axvline(res.t_fine[i], color=_style(run, horizons)["color"], alpha=0.25,
                           lw=0.8)
        a1.set_ylabel("|p_r - p| (m)")
        a2.set_ylabel("yaw error (rad)")
        a2.set_xlabel("t (s)")
        a1.set_title(f"{case.name}: tracking errors ({case.weights_label})", fontsize=10)
        a1.legend(fontsize=7, ncol=2)
        for a in (a1, a2):
            a.grid(alpha=0.3)
        names.append(_save(fig, out_dir, f"{case.name}_errors.png"))

        # Lyapunov value
        fig, ax = plt.subplots(figsize=(6.4, 3.4))
        for run, res in runs:
            ax.semilogy(res.t, np.maximum(res.V, 1e-12), label=_label(run),
                        **_style(run, horizons))
        ax.set_xlabel("t (s)")
        ax.set_ylabel("V = |z1|^2/2 + |z2|^2/2")
        ax.set_title(f"{case.name}: Lyapunov value V(t)", fontsize=10)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7, ncol=2)
        names.append(_save(fig, out_dir, f"{case.name}_lyapunov.png"))

        # inputs against u_max (for short-horizon cases: lbsc + the shortest horizon)
        shown = runs
        if len(horizons) > 1:
            shown = [(r, s) for r, s in runs if r.horizon in (None, horizons[0])]
        fig, axes = plt.subplots(4, 1, figsize=(6.4, 6.4), sharex=True)
        names_u = ["u_x fwd (m/s)", "u_y left (m/s)", "u_z up (m/s)", "u_psi (rad/s)"]
        for i, ax in enumerate(axes):
            for run, res in shown:
                ax.step(res.t, res.u[:, i], where="post", label=_label(run),
                        **_style(run, horizons))
            umax = float(runs[0][1].u_max[i])
            ax.axhline(umax, color="k", lw=0.8, ls=":")
            ax.axhline(-umax, color="k", lw=0.8, ls=":")
            ax.set_ylabel(names_u[i], fontsize=8)
            ax.grid(alpha=0.3)
        axes[0].set_title(f"{case.name}: inputs (dotted: +-u_max)", fontsize=10)
        axes[0].legend(fontsize=7, ncol=3)
        axes[-1].set_xlabel("t (s)")
        names.append(_save(fig, out_dir, f"{case.name}_inputs.png"))
    return names


def _save(fig: Any, out_dir: Path, name: str) -> str:
    fig.tight_layout()
    fig.savefig(out_dir / name, dpi=90)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return name


# ----------------------------------------------------------------------------- markdown


def _f(v: Any, nd: int = 3) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.{nd}f}"
    return str(v)


def _g(v: float | None) -> str:
    return "–" if v is None else f"{v:.2g}"


def _span(values: list[float]) -> str:
    lo, hi = min(values), max(values)
    return f"{lo:.3f}" if f"{lo:.3f}" == f"{hi:.3f}" else f"{lo:.3f}–{hi:.3f}"


def _rows_of(payload: dict[str, Any], case: str) -> list[dict[str, Any]]:
    return [r for r in payload["rows"] if r["case"] == case]


def _find(rows: list[dict[str, Any]], controller: str, horizon: int | None):
    for r in rows:
        if r["controller"] == controller and r["horizon"] == horizon:
            return r
    return None


def _bad(r: dict[str, Any]) -> bool:
    return bool(r["diverged"]) or (r["final_err_m"] or 0.0) > BAD_FINAL_ERR_M


def render_markdown(payload: dict[str, Any], figures: list[str]) -> str:
    """results.md: settings, the table, Theorem 1, and a discussion derived from the numbers."""
    s = payload["settings"]
    out: list[str] = []
    out.append("# Reproduction of the seed paper's study (offline closed loop)\n")
    out.append(
        "Generated by `gcs reproduce`"
        + (" --quick (shortened runs: not the study's numbers)" if payload["quick"] else "")
        + f". NMPC solver: **{payload['solver']}**. Plant = the controllers' model without wind "
        "(except in the robustness case). "
        f"Model S = diag{tuple(s['S'])}, F = diag{tuple(s['F'])} (1/s), u_max = {s['u_max']} "
        f"(m/s, rad/s) on every axis; LBSC alpha1 = {s['alpha1']}, alpha2 = {s['alpha2']}; "
        f"delta = {s['delta_s']} s; paper weights Q = diag{tuple(s['Q'])}, R = "
        f"diag{tuple(s['R'])}, Q_terminal = Q; obstacle lambda = {s['obstacle_lambda']}, "
        f"k = {s['obstacle_k']}. `lbsc` = saturate(h(x)); `nmpc` = P(x) without (1d); `lmpc` = "
        "P(x) with (1d) (the paper's proposal: (1d) at every step, saturate(h(x)) when it has "
        "no solution in the input box). Both MPCs fall back to saturate(h(x)) on any "
        "solver failure (counted under *fallbacks*). The `lmpc` rows of the `*_release` / "
        "`*_relax` cases are the product's default handling of (1d) on the same scenario: "
        f"released while the obstacle potential is active (J_oa >= "
        f"{s['default_1d']['release_potential']} lambda at the vehicle, its predicted or its "
        "reference positions), and, when (1d) is infeasible in the box, relaxed to g'u_0 >= "
        f"{s['default_1d']['relax_fraction']} sum_i |g_i| u_max_i instead of the fallback.\n"
    )
    out.append("## Cases\n")
    for name, c in s["cases"].items():
        if c.get("base"):
            out.append(
                f"- **{name}** — the **{c['base']}** scenario flown by `lmpc` with the "
                "default (1d) handling (release near obstacles, relax when infeasible)."
            )
            continue
        obs = "; ".join(
            f"sphere at {tuple(o['center'])} r = {o['radius']} m, r_s = {o['safety_radius']} m"
            for o in c["obstacles"]
        ) or "no obstacle"
        dist = ""
        if c.get("wind_enu_m_s") is not None or c.get("plant_mismatch_scale") is not None:
            g = c.get("gust")
            dist = (
                f"; constant wind {tuple(c['wind_enu_m_s'] or (0, 0, 0))} m/s ENU"
                + (f" plus OU gusts sigma {tuple(g['sigma_m_s'])} m/s, tau {g['tau_s']} s, "
                   f"seed {g['seed']}" if g else "")
                + (f"; plant S and F scaled by {c['plant_mismatch_scale']} (slower velocity "
                   "loops than the controllers' model)" if c.get("plant_mismatch_scale") else "")
            )
        out.append(
            f"- **{name}** — {c['title']}: {c['duration_s']:.0f} s, start "
            f"{c['start_error_m']:.2f} m off the reference (x0 = "
            f"[{', '.join(f'{v:.2f}' for v in c['x0'][:4])}], at rest), {obs}; {c['weights']}"
            f"{dist}."
        )
    out.append(
        "\nReference for every case: a 2 m circle about (0, 0, 1.5) m, period 20 s, CCW, "
        "tangent yaw, starting at (0, -2, 1.5) m.\n"
    )
    out.append("## Results\n")
    out.append(
        "| case | controller | N | RMSE m | max err m | final err m | yaw RMSE rad | "
        "min clearance m | max abs u | u_max viol. | fallbacks | (1d) infeas. / viol. / active "
        "| (1d) released / relaxed | V rise | solve ms median / p99 | diverged |"
    )
    out.append("|" + "---|" * 16)
    for r in payload["rows"]:
        clear = ", ".join(_f(c, 2) for c in r["min_clearance_m"]) or "–"
        out.append(
            f"| {r['case']} | {r['controller']} | {_f(r['horizon'])} | {_f(r['rmse_m'])} | "
            f"{_f(r['max_err_m'])} | {_f(r['final_err_m'])} | {_f(r['yaw_rmse_rad'])} | "
            f"{clear} | {', '.join(_f(v, 2) for v in r['max_abs_u'])} | "
            f"{r['u_max_violations']} | {r['fallbacks']} | "
            f"{r['infeasible_1d_steps']} / {r['violated_1d_steps']} / "
            f"{_f(r['active_1d_steps'])} | "
            + (f"{r['released_1d_steps']} / {r['relaxed_1d_steps']}"
               if r.get("released_1d_steps") is not None else "–")
            + f" | {_g(r['v_rise'])} | "
            f"{_f(r['solve_ms_median'], 2)} / {_f(r['solve_ms_p99'], 2)} | "
            f"{_f(r['diverged'])} |"
        )
    n_steps = {r["case"]: r["steps"] for r in payload["rows"]}
    out.append(
        f"\nSteps per run: {', '.join(f'{k} {v}' for k, v in n_steps.items())} (delta = "
        f"{s['delta_s']} s). *min clearance*: least distance from the vehicle's centre to the "
        "obstacle's physical surface over the fine plant trajectory (negative = inside). "
        "*(1d) infeas.*: steps at which no input in the box |u_i| <= u_max satisfies the "
        "stability constraint (sum_i |g_i| u_max < g'h); *viol.*: steps whose flown u_0 breaks "
        "(1d) (for the paper's `lmpc` only possible on fallback steps); *active*: `lmpc` steps "
        "with u_0 on the constraint (margin ~ 0), all against the true h(x) (so released and "
        "relaxed steps of the default variant can count as *viol.*). *(1d) released / "
        "relaxed*: `lmpc` steps on which the controller dropped (1d) near the obstacle / "
        "lowered its right-hand side. *V rise*: the largest rise of V(t_k) above its running "
        "minimum, as a fraction of V(0) (0 = V never increased). Times: the solver's wall time "
        "per step on this machine (LBSC: evaluating h).\n"
    )
    out.append(_theorem_section(payload))
    out.append(_discussion(payload))
    out.append("## Figures\n")
    for name in figures:
        out.append(f"![{name}]({name})")
    out.append("")
    return "\n".join(out) + "\n"


def _theorem_section(payload: dict[str, Any]) -> str:
    lines = ["## Theorem 1 (condition (2)), evaluated as written\n"]
    lines.append(
        "| case | lhs at x0 | u_max | margin | holds | lhs at zero initial error | "
        "sbar*l | 2 sqrt2 l^2 | etabar1 | etabar2 | l | m |"
    )
    lines.append("|" + "---|" * 12)
    for name, t in payload["theorem1"].items():
        tm = t["terms"]
        lines.append(
            f"| {name} | {t['lhs']:.2f} | {t['u_max']:.2f} | {t['margin']:+.2f} | "
            f"{_f(t['satisfied'])} | {t['zero_error_lhs']:.2f} | {tm['sbar_l']:.2f} | "
            f"{tm['two_sqrt2_l2']:.2f} | {tm['etabar1']:.3f} | {tm['etabar2']:.3f} | "
            f"{tm['l']:.2f} | {tm['m']:.2f} |"
        )
    lines.append(
        "\netabar1 = sup ||eta_r_dot||_inf and etabar2 = sup ||eta_r_ddot||_inf over the run "
        "(see controller.theorem for this reading of Lemma 1)."
    )
    holds = [n for n, t in payload["theorem1"].items() if t["satisfied"]]
    zero_fails = all(not t["zero_error_satisfied"] for t in payload["theorem1"].values())
    if not holds:
        t0 = next(iter(payload["theorem1"].values()))
        text = (
            "\nCondition (2) fails in every case, so Theorem 1 gives no recursive-feasibility "
            "guarantee for any of these flights."
        )
        if zero_fails:
            text += (
                " It fails even for a vehicle that starts exactly on the reference (lhs "
                f"{t0['zero_error_lhs']:.2f} > u_max {t0['u_max']:.2f}): with sbar = ||S||_inf = "
                f"{t0['terms']['sbar']:.0f} 1/s and fbar = ||F^-1||_inf = {t0['terms']['fbar']:.2f}"
                f" s, the reference speed alone (etabar1 = {t0['terms']['etabar1']:.3f} m/s) "
                "makes sqrt2 fbar (sbar etabar1 + etabar2 + 2 sqrt2 etabar1^2) exceed u_max, "
                "whatever alpha1 and alpha2 (at zero error l = etabar1 and m = 0 do not depend "
                "on the gains). The theorem cannot certify the paper's own setting."
            )
        lines.append(text)
    else:
        lines.append(f"\nCondition (2) holds for: {', '.join(holds)}.")
    return "\n".join(lines) + "\n"


def _obstacle_discussion(payload: dict[str, Any], not_reproduced: list[str]) -> list[str]:
    out: list[str] = []
    ob_rows = _rows_of(payload, "obstacle")
    if not ob_rows:
        return out
    out.append("### Obstacle case\n")
    ob = payload["settings"]["cases"]["obstacle"]["obstacles"][0]
    for r in ob_rows:
        dist = r["min_center_distance_m"][0]
        where = (
            "inside the physical radius" if dist < ob["radius"]
            else "inside r_s" if dist < ob["safety_radius"] else "outside r_s"
        )
        active = (
            f", (1d) active on {r['active_1d_steps']} of {r['steps']} steps"
            if r["active_1d_steps"] is not None else ""
        )
        out.append(
            f"- `{r['controller']}`: closest approach {dist:.2f} m from the obstacle centre "
            f"(clearance {r['min_clearance_m'][0]:+.2f} m to the {ob['radius']} m surface, "
            f"{where}); RMSE {r['rmse_m']:.3f} m, yaw RMSE {r['yaw_rmse_rad']:.3f} rad, "
            f"{r['fallbacks']} fallbacks{active}; "
            + ("V never rose; " if not r["v_rise"] else
               f"largest climb of V {r['v_rise_from']:.3g} -> {r['v_rise_to']:.3g} (V(0) = "
               f"{r['v_initial']:.3g}); ")
            + f"mean input change per step {r['input_variation']:.3f}."
        )
    lb, nm, lm = (_find(ob_rows, "lbsc", None), _find(ob_rows, "nmpc", 20),
                  _find(ob_rows, "lmpc", 20))
    if not (lb and nm and lm):
        return out + [""]
    c_lb, c_nm, c_lm = (r["min_clearance_m"][0] for r in (lb, nm, lm))
    out.append("")
    if c_lm < c_nm - 0.05:
        closer = (
            "closer to LBSC alone, which ignores the obstacle, than to the unconstrained NMPC"
            if (c_lm - c_lb) < 0.5 * (c_nm - c_lb) else "between LBSC alone and the NMPC"
        )
        out.append(
            "**The stability constraint works against obstacle avoidance.** The unconstrained "
            f"NMPC keeps {c_nm:+.2f} m of clearance, the proposed `lmpc` {c_lm:+.2f} m "
            f"({closer}; LBSC {c_lb:+.2f} m). The reason is structural: (1d) requires "
            "dV/dt under u_0 to be at most dV/dt under h(x), which is "
            "-alpha1|z1|^2 - alpha2|z2|^2 <= 0, and V measures tracking error only. In "
            "continuous time V could then never increase, so a vehicle that has converged to a "
            "reference running through the obstacle could never leave it. What avoidance "
            "`lmpc` does achieve comes from the sampled-data gap: (1d) is imposed at the "
            "sampling instant only, inputs orthogonal to g = F'R'z2 change V only at second "
            "order, and over the held step V can grow (here it climbed from "
            f"{lm['v_rise_from']:.3g} to {lm['v_rise_to']:.3g}, against "
            f"{nm['v_rise_from']:.3g} to {nm['v_rise_to']:.3g} for `nmpc`), at the price of "
            "bang-bang chattering (mean input change per step "
            f"{lm['input_variation']:.3f} vs {nm['input_variation']:.3f} for `nmpc`; see the "
            "inputs figure)."
        )
        if c_lm < 0:
            not_reproduced.append(
                "Integrated tracking and obstacle avoidance with (1d): with lambda = 50, k = 5 "
                "the proposed controller passed through the obstacle's physical radius "
                f"(clearance {c_lm:+.2f} m); the unconstrained NMPC avoided it "
                f"({c_nm:+.2f} m)."
            )
    else:
        out.append(
            f"`lmpc` keeps {c_lm:+.2f} m and `nmpc` {c_nm:+.2f} m of clearance: the "
            "constraint did not prevent the avoidance in this run."
        )
    inside = [r["controller"] for r in ob_rows if r["min_clearance_m"][0] < 0]
    entered = [r["controller"] for r in ob_rows if r["entered_safety_radius"][0]]
    if entered:
        out.append(
            f"\nThe potential is soft: {', '.join(f'`{c}`' for c in entered)} entered the "
            f"r_s = {ob['safety_radius']} m safety radius"
            + (f", and {', '.join(f'`{c}`' for c in inside)} the physical radius itself"
               if inside else "")
            + ". Only clearance measured against the physical radius says whether a flight "
            "was safe."
            + (" With the paper's lambda and k the unconstrained NMPC did stay outside r_s."
               if not nm["entered_safety_radius"][0] else "")
        )
        if "lmpc" in entered:
            mpc_in = [c for c in entered if c != "lbsc"]
            not_reproduced.append(
                "Safety radius: the soft potential does not keep the vehicle outside r_s "
                f"({', '.join(mpc_in)} entered it)."
            )
    if lm["rmse_m"] < nm["rmse_m"]:
        out.append(
            f"\nTracking error is lower with `lmpc` (RMSE {lm['rmse_m']:.3f} vs "
            f"{nm['rmse_m']:.3f} m, yaw {lm['yaw_rmse_rad']:.3f} vs {nm['yaw_rmse_rad']:.3f} "
            "rad) — because it leaves the reference less around the obstacle, not because it "
            "tracks better in general (LBSC alone: RMSE "
            f"{lb['rmse_m']:.3f} m)."
        )
    out.append("")
    return out


def _short_horizon_discussion(payload: dict[str, Any], not_reproduced: list[str]) -> list[str]:
    out: list[str] = []
    sh_cases = [n for n, c in payload["settings"]["cases"].items()
                if n.startswith("short_horizon") and not c.get("base")]
    if not sh_cases:
        return out
    out.append("### Short horizons (what the stability constraint is for)\n")
    paper_bad: list[int] | None = None
    any_variant_effect = False
    for cname in sh_cases:
        cr = _rows_of(payload, cname)
        weights = payload["settings"]["cases"][cname]["weights"]
        horizons = sorted({r["horizon"] for r in cr if r["horizon"] is not None})
        bad_nm = [n for n in horizons if (r := _find(cr, "nmpc", n)) and _bad(r)]
        bad_lm = [n for n in horizons if (r := _find(cr, "lmpc", n)) and _bad(r)]
        if cname == "short_horizon":
            paper_bad = bad_nm
        elif bad_nm and not bad_lm:
            any_variant_effect = True
        parts = []
        for n in horizons:
            a, b = _find(cr, "nmpc", n), _find(cr, "lmpc", n)
            if a and b:
                parts.append(
                    f"N = {n}: nmpc final {a['final_err_m']:.2f} m (max {a['max_err_m']:.2f}), "
                    f"lmpc final {b['final_err_m']:.2f} m (max {b['max_err_m']:.2f})"
                )
        if bad_nm:
            verdict = (
                f"the unconstrained NMPC performs badly (final error > {BAD_FINAL_ERR_M} m or "
                f"diverged) at N = {', '.join(map(str, bad_nm))}; the constrained one "
                + ("ends within that bound at every N" if not bad_lm
                   else f"also fails at N = {', '.join(map(str, bad_lm))}")
            )
        else:
            verdict = (
                "the unconstrained NMPC ends within "
                f"{BAD_FINAL_ERR_M} m at every N; (1d) makes no stability difference here"
            )
        lb = _find(cr, "lbsc", None)
        lbtxt = f"; lbsc final {lb['final_err_m']:.2f} m" if lb else ""
        out.append(f"- **{cname}** ({weights}): {verdict}. " + "; ".join(parts) + lbtxt + ".")
    out.append("")
    if paper_bad is not None and not paper_bad:
        cr = _rows_of(payload, "short_horizon")
        nm_r = [r["rmse_m"] for r in cr if r["controller"] == "nmpc"]
        lm_r = [r["rmse_m"] for r in cr if r["controller"] == "lmpc"]
        lb = _find(cr, "lbsc", None)
        text = (
            "With the paper's weights (terminal weight = Q) no instability appeared for (1d) to "
            "cure, even at N = 3 (0.15 s of prediction) from 3.7 m and 2.5 rad off: the plant "
            "is open-loop stable and the position weight dominates the short-horizon cost, so "
            "the unconstrained NMPC converges."
        )
        if nm_r and lm_r and max(nm_r) < min(lm_r):
            text += (
                f" It even has the lower RMSE ({_span(nm_r)} m against {_span(lm_r)} m for "
                "`lmpc`"
                + (f"; LBSC {lb['rmse_m']:.3f} m" if lb else "")
                + "): while h(x) is saturated, (1d) is infeasible on the steps counted under "
                "*(1d) infeas.* and the constrained controller flies saturate(h(x)) there, "
                "i.e. it *is* LBSC for the first part of the approach."
            )
        out.append(text)
        not_reproduced.append(
            "Short-horizon instability of the unconstrained NMPC: not seen with the paper's "
            "weights (N = 3, 5, 10 all converge)."
        )
    if any_variant_effect:
        out.append(
            "\nThe effect the paper describes does show once the cost is myopic: a heavy "
            "input weight (R = 10 I) or velocity weights as large as the position weights, "
            "each without a terminal cost. The short-horizon NMPC then barely moves or chases "
            "the reference velocity and lags by metres, while the constrained NMPC ends near "
            "the reference at every N, because (1d) forces V down at least as fast as under h "
            "at each step. Part of that is the fallback: while h(x) is saturated at the far "
            "start, (1d) is infeasible inside the input box on the steps counted under "
            "*(1d) infeas.*, and those steps fly saturate(h(x)), i.e. LBSC. These two "
            "variants were chosen after the paper-weight runs had shown no effect; they are "
            "reported alongside them, not instead of them."
        )
    out.append("")
    return out


def _robustness_discussion(payload: dict[str, Any], not_reproduced: list[str]) -> list[str]:
    cr = _rows_of(payload, "robustness")
    if not cr:
        return []
    out = ["### Robustness (wind, gusts, model mismatch)\n"]
    for r in cr:
        out.append(
            f"- `{r['controller']}`: RMSE {r['rmse_m']:.3f} m, max {r['max_err_m']:.3f} m, "
            f"final {r['final_err_m']:.3f} m, yaw RMSE {r['yaw_rmse_rad']:.3f} rad, "
            f"{r['fallbacks']} fallbacks."
        )
    nm, lm = _find(cr, "nmpc", 20), _find(cr, "lmpc", 20)
    if nm and lm:
        better = lm["rmse_m"] < 0.95 * nm["rmse_m"]
        worse = lm["rmse_m"] > 1.05 * nm["rmse_m"]
        out.append(
            "\nThe paper concludes that (1d) enhances robustness. Here, with the same "
            "disturbance realisation for every controller, "
            + (f"`lmpc` tracks better than `nmpc` (RMSE {lm['rmse_m']:.3f} vs "
               f"{nm['rmse_m']:.3f} m)." if better else
               f"`lmpc` tracks worse than `nmpc` (RMSE {lm['rmse_m']:.3f} vs "
               f"{nm['rmse_m']:.3f} m)." if worse else
               f"`lmpc` and `nmpc` track within 5 % of each other (RMSE {lm['rmse_m']:.3f} vs "
               f"{nm['rmse_m']:.3f} m).")
            + " Neither has integral action, so the constant wind leaves a steady offset in "
            "both. One disturbance seed is a single sample, not a statistic."
        )
        if not better:
            not_reproduced.append(
                "Enhanced robustness from (1d): not seen under wind, gusts and a 0.7x slower "
                f"plant (RMSE lmpc {lm['rmse_m']:.3f} m vs nmpc {nm['rmse_m']:.3f} m)."
            )
    out.append("")
    return out


def _default_variant_discussion(payload: dict[str, Any]) -> list[str]:
    """The product-default lmpc rows (variant cases) against the paper's lmpc and the NMPC."""
    cases = payload["settings"]["cases"]
    variants = [(n, c["base"]) for n, c in cases.items() if c.get("base")]
    if not variants:
        return []
    st = payload["settings"]
    d1 = st["default_1d"]
    rp, c = d1["release_potential"], d1["relax_fraction"]
    obs = [o for cs in cases.values() for o in cs["obstacles"]]
    r_s = obs[0]["safety_radius"] if obs else 0.8
    release_radius = math.sqrt(r_s**2 + math.log(1.0 / rp - 1.0) / st["obstacle_k"])
    out = ["### The default (1d) handling: release near obstacles, relax when infeasible\n"]
    out.append(
        "The product does not fly (1d) exactly as written. *Release*: while the obstacle "
        f"potential is active (J_oa >= {rp} lambda, i.e. within {release_radius:.2f} m of the "
        f"sphere's centre for r_s = {r_s} m, k = {st['obstacle_k']}, at the vehicle, along its "
        "previous prediction or along the reference over the horizon) the row is dropped; it "
        "re-engages on the first step the obstacle term is inactive, which is the OA -> TT "
        "switch the paper says (1d) is there to stabilise. *Relax*: when h(x) is outside the "
        f"box and g'h > {c} sum_i |g_i| u_max_i (always the case when (1d) has no solution in "
        f"the box), the right-hand side becomes {c} sum_i |g_i| u_max_i: V must still fall at "
        f"{c:.0%} of the fastest rate the bounds allow, and the optimiser (with its obstacle "
        "cost) keeps running instead of the obstacle-blind saturate(h(x)). Per run, default vs "
        "the paper's `lmpc` (and `nmpc`) on the same scenario:\n"
    )
    obstacle_notes: list[str] = []
    fb_default = fb_paper = 0
    chatter: list[tuple[float, float, str]] = []
    rmse_pairs: list[tuple[float, float, str]] = []
    bad_default: list[str] = []
    for vname, base in variants:
        brows = _rows_of(payload, base)
        for r in _rows_of(payload, vname):
            p = _find(brows, "lmpc", r["horizon"])
            nm = _find(brows, "nmpc", r["horizon"])
            if p is None:
                continue
            fb_default += r["fallbacks"]
            fb_paper += p["fallbacks"]
            chatter.append((r["input_variation"], p["input_variation"],
                            f"{vname} N = {r['horizon']}"))
            rmse_pairs.append((r["rmse_m"], p["rmse_m"], f"{vname} N = {r['horizon']}"))
            if _bad(r):
                bad_default.append(f"{vname} N = {r['horizon']}")
            clear = ""
            if r["min_clearance_m"]:
                c_d, c_p = r["min_clearance_m"][0], p["min_clearance_m"][0]
                c_n = nm["min_clearance_m"][0] if nm else None
                clear = (
                    f"clearance {c_d:+.2f} m (paper {c_p:+.2f} m"
                    + (f", nmpc {c_n:+.2f} m" if c_n is not None else "") + "); "
                )
                obstacle_notes.append(
                    f"On the obstacle case the default keeps {c_d:+.2f} m of clearance to the "
                    f"physical surface where the paper's formulation has {c_p:+.2f} m"
                    + (f" and the unconstrained NMPC {c_n:+.2f} m" if c_n is not None else "")
                    + f"; (1d) was released on {r['released_1d_steps']} of {r['steps']} steps "
                    "and enforced on the others"
                    + (f" (relaxed on {r['relaxed_1d_steps']})" if r["relaxed_1d_steps"] else "")
                    + f", and the run ends {r['final_err_m']:.3f} m from the reference (paper "
                    f"{p['final_err_m']:.3f} m)."
                )
            out.append(
                f"- **{vname}**, N = {r['horizon']}: {clear}fallbacks {r['fallbacks']} "
                f"(paper {p['fallbacks']}); released / relaxed {r['released_1d_steps']} / "
                f"{r['relaxed_1d_steps']} steps; RMSE {r['rmse_m']:.3f} m (paper "
                f"{p['rmse_m']:.3f}"
                + (f", nmpc {nm['rmse_m']:.3f}" if nm else "")
                + f"), final {r['final_err_m']:.3f} m (paper {p['final_err_m']:.3f}"
                + (f", nmpc {nm['final_err_m']:.3f}" if nm else "")
                + f"); mean input change per step {r['input_variation']:.3f} (paper "
                f"{p['input_variation']:.3f}); V rise {_g(r['v_rise'])} (paper "
                f"{_g(p['v_rise'])})."
            )
    out.append("")
    out += obstacle_notes
    text = (
        f"\nFallbacks over the default rows: {fb_default} (paper rows of the same scenarios: "
        f"{fb_paper})."
    )
    if bad_default:
        text += (f" The default ends more than {BAD_FINAL_ERR_M} m off in "
                 f"{', '.join(bad_default)}.")
    else:
        text += (f" Every default run ends within {BAD_FINAL_ERR_M} m of the reference, the "
                 "myopic and velocity-weighted short-horizon variants included: the relaxed "
                 "row still forces V down where the paper flies saturate(h(x)).")
    if chatter:
        worse = [n for d, p, n in chatter if d > 1.2 * p]
        better = [n for d, p, n in chatter if d < p / 1.2]
        text += (
            " Input chattering (mean input change per step): more than 1.2x the paper's in "
            f"{len(worse)} of {len(chatter)} runs"
            + (f" ({', '.join(worse)})" if worse else "")
            + f", less than 1/1.2 of it in {len(better)}"
            + (f" ({', '.join(better)})" if better else "") + "."
        )
        if worse:
            text += (
                f" Where it is higher, the relaxed row g'u_0 >= {c} max_box g'u leaves a "
                "corner of the box near the vertex sign(g) u_max: the inputs with large |g_i| "
                "sit on their bounds and those with small |g_i| share the rest and can jump "
                "between steps (mostly u_z and u_psi), where the paper's fallback flew the "
                "smooth saturate(h(x)). The closer relax_fraction is to 1, the smaller that "
                "corner and the stronger the chattering (see controller.nmpc for the "
                "measurements behind the default)."
            )
        better_release = [n for n in better if "_release" in n]
        if better_release:
            text += (
                f" In {', '.join(better_release)} it is lower because the released steps are "
                "the ones on which the paper's optimum rode the boundary of g'u_0 >= g'h (see "
                "the chattering section below)."
            )
        if len(better) > len(better_release):
            text += (
                " In the short-horizon runs where it is lower, the relaxed half-space leaves "
                "the cost enough room to pick smooth inputs."
            )
    rmse = rmse_pairs
    if rmse:
        lower = [n for d, p, n in rmse if d < 0.98 * p]
        higher = [n for d, p, n in rmse if d > 1.02 * p]
        text += (
            f" Position RMSE: lower than the paper's in {len(lower)} of {len(rmse)} runs"
            + (f" ({', '.join(lower)})" if lower else "")
            + f", higher in {len(higher)}" + (f" ({', '.join(higher)})" if higher else "")
            + ". Wherever the paper flies saturate(h(x)) the default lets the cost decide "
            "within the relaxed half-space, so the approach is only as good as the cost (the "
            "myopic and velocity-weighted costs were chosen to be bad); on the obstacle case "
            "a higher RMSE is the price of leaving the reference to go around the sphere."
        )
    out.append(text)
    out.append(
        "\nWhat the options give up: on released steps there is no Lyapunov condition at all "
        "(the run is then as stable as the unconstrained NMPC, which is what avoids the "
        f"obstacle); on relaxed steps dV/dt is bounded by {c:.0%} of the best decrease the box "
        "allows, not by dV/dt under h(x), so *viol.* counts them against the true h(x). The "
        "paper's Theorem 1 does not hold in any of these cases anyway (table above). Released "
        "and relaxed steps are not fallbacks: the optimiser's input is flown.\n"
    )
    return out


def _discussion(payload: dict[str, Any]) -> str:
    out = ["## Discussion\n"]
    rows = payload["rows"]
    not_reproduced: list[str] = []
    if any(not t["satisfied"] for t in payload["theorem1"].values()):
        not_reproduced.append(
            "Theorem 1: condition (2) is not met in any case (margins in the table above), "
            "not even at zero initial error; (1d) is actually infeasible on some steps."
        )
    out += _obstacle_discussion(payload, not_reproduced)
    out += _short_horizon_discussion(payload, not_reproduced)
    out += _robustness_discussion(payload, not_reproduced)
    out += _default_variant_discussion(payload)
    # the sections below are about the paper's formulation of (1d)
    lmpc_rows = [r for r in rows if r["controller"] == "lmpc" and r.get("variant") == "paper"]
    disturbed = {
        name for name, c in payload["settings"]["cases"].items()
        if c.get("wind_enu_m_s") is not None or c.get("plant_mismatch_scale") is not None
    }
    nominal = [r for r in lmpc_rows if r["case"] not in disturbed]
    rising = [r for r in nominal if r["v_increase_steps"] > 0]
    if rising:
        worst = max(rising, key=lambda r: r["v_rise"])
        ups = [r["v_increase_steps"] for r in rising]
        lb_ups = [r["v_increase_steps"] for r in rows
                  if r["controller"] == "lbsc" and r["case"] not in disturbed]
        out.append("### V is not monotone under the constrained NMPC (paper formulation)\n")
        out.append(
            f"In {len(rising)} of {len(nominal)} undisturbed `lmpc` runs V(t_k+1) > V(t_k) on "
            f"{min(ups)}–{max(ups)} steps (saturated LBSC under the same zero-order hold: "
            + (f"{max(lb_ups)} steps at most" if lb_ups and max(lb_ups) else "never")
            + f"). The largest climb: {worst['case']}, "
            f"N = {worst['horizon']}, from {worst['v_rise_from']:.3g} to "
            f"{worst['v_rise_to']:.3g} (V(0) = {worst['v_initial']:.3g}). (1d) is a condition "
            "on dV/dt at the sampling instant; with the input held for delta and an optimiser "
            "free to use the directions in which dV/dt is flat (inputs orthogonal to g), the "
            "sampled closed loop does not inherit the continuous-time decrease that Theorem "
            "2's argument relies on."
            + (f" In the other runs the climbs stay below {others:.1%} of V(0)."
               if (others := max((r["v_rise_to"] / r["v_initial"] for r in rising
                                  if r is not worst), default=None)) is not None else "")
            + "\n"
        )
        not_reproduced.append(
            "Monotone decrease of V under (1d): V rose in the sampled closed loop (on up to "
            f"{max(ups)} of {worst['steps']} steps; {worst['case']}: from "
            f"{worst['v_rise_from']:.3g} to {worst['v_rise_to']:.3g})."
        )
    chatter = []
    for r in lmpc_rows:
        twin = _find(_rows_of(payload, r["case"]), "nmpc", r["horizon"])
        if twin and r["input_variation"] > 3.0 * max(twin["input_variation"], 1e-6):
            chatter.append((r, twin))
    if chatter:
        worst_r, worst_t = max(chatter, key=lambda p: p[0]["input_variation"])
        out.append("### Input chattering under (1d) (paper formulation)\n")
        out.append(
            f"In {len(chatter)} of {len(lmpc_rows)} `lmpc` runs the mean input change per step "
            "(sum over the four axes of |u_k+1 - u_k|) is more than three times that of the "
            f"unconstrained NMPC with the same horizon (worst: {worst_r['case']}, N = "
            f"{worst_r['horizon']}: {worst_r['input_variation']:.3f} against "
            f"{worst_t['input_variation']:.3f}). The constraint is active on most steps, so "
            "the optimum sits on the boundary of the half-space g'u_0 >= g'h, whose normal "
            "g = F'R(psi)'z2 follows the direction of the velocity error z2; near the reference "
            "z2 is small and its direction swings from step to step, and u_0 jumps with it "
            "(see the inputs figures). A real velocity loop would see this as a bang-bang "
            "setpoint; the paper does not mention it.\n"
        )
        not_reproduced.append(
            "Smooth control: with (1d) the first input chatters (mean input change per step "
            f"up to {worst_r['input_variation']:.2f} against {worst_t['input_variation']:.2f} "
            "without it)."
        )
    mpc_rows = [r for r in rows if r["controller"] != "lbsc"]
    if mpc_rows:
        viol = sum(r["u_max_violations"] for r in mpc_rows)
        fb = sum(r["fallbacks"] for r in mpc_rows)
        reasons = sorted({x for r in mpc_rows for x in r["fallback_reasons"]})
        med = [r["solve_ms_median"] for r in mpc_rows if r["solve_ms_median"] is not None]
        p99 = [r["solve_ms_p99"] for r in mpc_rows if r["solve_ms_p99"] is not None]
        fb_infeasible = sum(r["fallbacks_on_infeasible_1d"] for r in mpc_rows)
        out.append("### Constraints and computation\n")
        out.append(
            f"Input-bound violations over all MPC runs: {viol}. Fallbacks: {fb} "
            f"(reasons: {'; '.join(reasons) if reasons else 'none'})"
            + (", every one of them on a step where (1d) has no solution inside the input box"
               if fb and fb_infeasible == fb else "")
            + ". Solver "
            f"`{payload['solver']}`: median step time {min(med):.2f}–{max(med):.2f} ms, p99 up "
            f"to {max(p99):.2f} ms across runs (delta = {payload['settings']['delta_s'] * 1e3:.0f}"
            " ms).\n"
        )
    if not_reproduced:
        out.append("### Where the paper's claims did not reproduce\n")
        out += [f"{i}. {t}" for i, t in enumerate(not_reproduced, 1)]
        out.append("")
    return "\n".join(out) + "\n"


# ----------------------------------------------------------------------------- CLI


def register(app: typer.Typer) -> None:
    @app.command("reproduce")
    def reproduce(
        out: Path = typer.Option(Path("results"), "--out", help="Output directory."),
        quick: bool = typer.Option(False, "--quick", help="Much shorter runs (for tests)."),
        solver: str = typer.Option(
            "ipopt", "--solver", help="NMPC back-end: ipopt (converged NLP) or fast (RTI)."
        ),
    ) -> None:
        """Run the paper's study offline (obstacle case, short horizons) into OUT."""
        from rich.console import Console
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

        if solver not in ("ipopt", "fast"):
            typer.echo(f"--solver must be 'ipopt' or 'fast', got {solver!r}", err=True)
            raise typer.Exit(2)
        console = Console()
        with Progress(
            TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed}/"
            "{task.total}"), TimeElapsedColumn(), console=console, transient=False,
        ) as progress:
            state: dict[str, Any] = {}

            def start(label: str, n: int) -> None:
                state["task"] = progress.add_task(label, total=n)

            def step(k: int, n: int) -> None:
                progress.update(state["task"], completed=k)

            payload = run_study(out, quick=quick, solver=solver, on_run_start=start,
                                on_step=step)
        n_viol = sum(r["u_max_violations"] for r in payload["rows"])
        console.print(
            f"wrote {out / 'results.json'}, {out / 'results.md'} and figures "
            f"({len(payload['rows'])} runs, solver {solver}, {n_viol} input-bound violations)"
        )
