"""`gcs reproduce [--out DIR] [--quick] [--solver ipopt|fast]`: the seed paper's study, offline.

Every run is a closed loop of ``controller.simulate`` (plant = the controller's model, no
wind, except in the robustness case) on the paper's scenario (``study.scenario``: model
S = diag(-2, -2, -3, -5), F = diag(2, 2, 3, 5) (1/s), u_max = 1 (m/s, m/s, m/s, rad/s), LBSC
gains alpha1 = alpha2 = 1, delta = 0.05 s).

Cases
-----
* ``obstacle``: the paper's scenario: 2 m circle about (0, 0, 1.5) m, period 20 s, CCW,
  tangent yaw, starting at (2, 0, 1.5) (phase 0), sphere obstacle (radius 0.3 m, r_s 0.8 m) at
  (2, 0, 1.5) on the path (the reference starts and ends the lap inside it); lambda 50, k 5;
  start 0.87 m off the reference (offset (0.5, -0.5, 0.5) m, at rest, reference heading);
  N = 20. Flown by ``lbsc`` (saturate(h)), ``nmpc`` (no stability constraint) and ``lmpc``
  (with constraint (1d)).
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
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from controller.lbsc import LbscController
from controller.lyapunov import auxiliary_law, constraint_gradient
from controller.nmpc import NmpcConfig, NmpcController
from controller.simulate import GustModel, simulate
from controller.theorem import theorem1_check
from study.figures import write_figures
from study.results_md import render_markdown
from study.scenario import (
    OBSTACLE_K,
    OBSTACLE_LAMBDA,
    PAPER_DELTA_S,
    PAPER_F,
    PAPER_GAINS,
    PAPER_Q,
    PAPER_R,
    PAPER_S,
    PAPER_U_MAX,
    REFERENCE_TEXT,
    paper_gains,
    paper_model,
    paper_obstacle,
    paper_reference,
    start_state,
)

CONTROLLER_ORDER = ("lbsc", "nmpc", "lmpc")
#: Position and yaw offset of the short-horizon cases' far start (m ENU, rad): 3.67 m off.
FAR_OFFSET_M = (-2.5, -2.5, -1.0)
FAR_YAW_OFFSET_RAD = 2.5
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
    runs = tuple(Run("lmpc", r.horizon, "default") for r in case.runs if r.controller == "lmpc")
    return replace(
        case, name=f"{case.name}_{suffix}", runs=runs, base=case.name,
        title=f"{case.title}; lmpc with the default (1d) handling (release near obstacles, "
        "relax when infeasible)",
    )


def build_cases(quick: bool = False) -> list[Case]:
    """The study's cases (``quick``: a shorter obstacle pass and one short-horizon variant with
    N = 3 only, for the test)."""
    circle = paper_reference()
    x0_obstacle = start_state(circle)
    x0_far = start_state(circle, FAR_OFFSET_M, FAR_YAW_OFFSET_RAD)
    sphere = paper_obstacle()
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
    gains = paper_gains()
    if run.controller == "lbsc":
        return LbscController(model, gains, horizon_steps=1, delta=PAPER_DELTA_S)

    if run.controller not in ("nmpc", "lmpc") or run.horizon is None:
        raise ValueError(f"unknown run {run!r}: controller must be lbsc, nmpc or lmpc")
    if run.variant not in VARIANTS:
        raise ValueError(f"unknown (1d) variant {run.variant!r}: one of {tuple(VARIANTS)}")
    cfg = NmpcConfig(
        N=run.horizon, delta=PAPER_DELTA_S, gains=gains, obstacle_lambda=OBSTACLE_LAMBDA,
        obstacle_k=OBSTACLE_K,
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
    gains = paper_gains()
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
            "duration_s": float(len(res.t) * PAPER_DELTA_S),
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
    gains = paper_gains()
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
    if solver not in ("ipopt", "fast"):
        raise ValueError(f"solver must be 'ipopt' or 'fast', got {solver!r}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    model = paper_model()
    cases = build_cases(quick)
    rows, sims = fly_cases(cases, model, solver, on_run_start, on_step)
    theorem = {case.name: theorem_report(case, model) for case in cases if case.base is None}
    payload = {
        "solver": solver,
        "quick": quick,
        "settings": study_settings(cases),
        "theorem1": theorem,
        "rows": rows,
    }
    (out_dir / "results.json").write_text(json.dumps(payload, indent=2, allow_nan=False) + "\n")
    figures = write_figures(out_dir, cases, sims)
    (out_dir / "results.md").write_text(render_markdown(payload, figures))
    return payload


def fly_cases(
    cases: list[Case],
    model: Any,
    solver: str,
    on_run_start: Callable[[str, int], None] | None = None,
    on_step: Callable[[int, int], None] | None = None,
) -> tuple[list[dict[str, Any]], dict[str, list[tuple[Run, Any]]]]:
    """Fly every run of every case in order (``controller.simulate``, the NMPC on
    ``solver``): the results.json rows, and per case name its (run, SimResult) pairs for the
    figures. ``on_run_start(label, n_steps)`` before each run, ``on_step(k, n)`` after each
    step."""
    rows: list[dict[str, Any]] = []
    sims: dict[str, list[tuple[Run, Any]]] = {}
    for case in cases:
        sims[case.name] = []
        for run in case.runs:
            label = f"{case.name}: {run.controller}" + (
                f" N={run.horizon}" if run.horizon else ""
            )
            n_steps = int(round(case.duration_s / PAPER_DELTA_S))
            if on_run_start is not None:
                on_run_start(label, n_steps)
            ctrl = RecordingController(make_controller(run, case, model, solver))
            res = simulate(
                ctrl, case.reference, None, case.x0, case.duration_s, PAPER_DELTA_S,
                obstacles=case.obstacles, wind=case.wind, gust=case.gust,
                mismatch=case.mismatch, seed=case.seed, progress=on_step,
            )
            sims[case.name].append((run, res))
            rows.append(make_row(case, run, res, solver, model, ctrl.constraints))
    return rows, sims


def study_settings(cases: list[Case]) -> dict[str, Any]:
    """results.json's ``settings``: the paper's model, gains and weights, the default (1d)
    handling, and each case's set-up."""
    return {
        "reference": REFERENCE_TEXT,
        "S": list(PAPER_S),
        "F": list(PAPER_F),
        "u_max": PAPER_U_MAX,
        "delta_s": PAPER_DELTA_S,
        "alpha1": PAPER_GAINS[0],
        "alpha2": PAPER_GAINS[1],
        "Q": list(PAPER_Q),
        "R": list(PAPER_R),
        "obstacle_lambda": OBSTACLE_LAMBDA,
        "obstacle_k": OBSTACLE_K,
        "default_1d": _default_1d_settings(),
        "cases": {c.name: _case_settings(c) for c in cases},
    }


def _case_settings(c: Case) -> dict[str, Any]:
    """One case in results.json: title, duration, start, weights, disturbances, obstacles."""
    return {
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
