"""`gcs reproduce [--out DIR] [--quick] [--solver ipopt|fast]`: the seed paper's study, offline.

Every run is a closed loop of ``controller.simulate`` (plant = the controller's model, no
wind) with the paper's model S = diag(-2, -2, -3, -5), F = diag(2, 2, 3, 5) (1/s),
u_max = 1 (m/s, m/s, m/s, rad/s), LBSC gains alpha1 = alpha2 = 1, delta = 0.05 s.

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

The two variants are there because with the paper's weights the unconstrained NMPC converges
at every horizon tried; the variants are the settings in which it does not (see results.md).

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


@dataclass(frozen=True)
class Run:
    """One closed loop: controller kind (lbsc|nmpc|lmpc) and horizon N (None for lbsc)."""

    controller: str
    horizon: int | None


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
    if quick:
        cases = [c for c in cases if c.name in ("obstacle", "short_horizon_myopic")]
    return cases


def make_controller(run: Run, case: Case, model: Any, solver: str) -> Any:
    """LbscController or NmpcController for ``run`` in ``case``."""
    from controller.lbsc import LbscController

    gains = study_gains()
    if run.controller == "lbsc":
        return LbscController(model, gains, horizon_steps=1, delta=STUDY_DELTA)
    from controller.nmpc import NmpcConfig, NmpcController

    if run.controller not in ("nmpc", "lmpc") or run.horizon is None:
        raise ValueError(f"unknown run {run!r}: controller must be lbsc, nmpc or lmpc")
    cfg = NmpcConfig(
        N=run.horizon, delta=STUDY_DELTA, gains=gains, obstacle_lambda=50.0, obstacle_k=5.0,
        stability_constraint=run.controller == "lmpc", obstacle_cost=bool(case.obstacles),
        solver=solver, max_obstacles=max(1, len(case.obstacles)), **case.weights,
    )
    return NmpcController(model, cfg, case.obstacles)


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
    (|g'(u_0 - h)| <= tol); steps after which V grew; and the largest factor by which V rose
    above its running minimum (1 = V never rose)."""
    from controller.lyapunov import auxiliary_law, constraint_gradient

    gains = study_gains()
    batch = reference.sample_many(res.t)
    infeasible = violated = active = 0
    for k in range(len(res.t)):
        ref_k = batch[k]
        g = constraint_gradient(res.x[k], ref_k, model, gains)
        h = auxiliary_law(res.x[k], ref_k, model, gains)
        box_max = float(np.abs(g) @ model.u_max)
        tol = 1e-6 * max(1.0, box_max)
        margin = float(g @ (res.u[k] - h))
        if box_max < float(g @ h) - tol:
            infeasible += 1
        if margin < -tol:
            violated += 1
        elif abs(margin) <= tol:
            active += 1
    V = res.V
    dv = np.diff(V)
    v_up = int(np.count_nonzero(dv > 1e-9 * np.maximum(1.0, V[:-1])))
    run_min = np.minimum.accumulate(np.maximum(V, 1e-300))
    rise = float(np.max(V / run_min)) if len(V) else float("nan")
    return {
        "infeasible_1d_steps": infeasible,
        "violated_1d_steps": violated,
        "active_1d_steps": active if controller == "lmpc" else None,
        "v_increase_steps": v_up,
        "v_rise_factor": rise,
    }


def make_row(case: Case, run: Run, res: Any, solver: str, model: Any) -> dict[str, Any]:
    """One results.json row (required keys first, then extra diagnostics)."""
    m = res.metrics()
    row: dict[str, Any] = {"case": case.name, "controller": run.controller, "horizon": run.horizon}
    row.update(m)
    reasons = sorted({r for r in res.fallback_reason if r})
    row.update(
        {
            "solver": None if run.controller == "lbsc" else solver,
            "weights": case.weights_label,
            "duration_s": float(len(res.t) * STUDY_DELTA),
            "steps": int(len(res.t)),
            "diverge_reason": res.diverge_reason,
            "min_center_distance_m": [
                float(c + ob.radius) for c, ob in zip(m["min_clearance_m"], case.obstacles)
            ],
            "entered_safety_radius": [
                bool(c + ob.radius < ob.safety_radius)
                for c, ob in zip(m["min_clearance_m"], case.obstacles)
            ],
            "fallback_reasons": reasons,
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
            ctrl = make_controller(run, case, model, solver)
            res = simulate(
                ctrl, case.reference, None, case.x0, case.duration_s, STUDY_DELTA,
                obstacles=case.obstacles, progress=on_step,
            )
            sims[case.name].append((run, res))
            rows.append(make_row(case, run, res, solver, model))
    theorem = {case.name: theorem_report(case, model) for case in cases}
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
            "cases": {
                c.name: {
                    "title": c.title,
                    "duration_s": c.duration_s,
                    "x0": [float(v) for v in c.x0],
                    "start_error_m": float(
                        np.linalg.norm(c.reference.sample(0.0).eta[:3] - c.x0[:3])
                    ),
                    "weights": c.weights_label,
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


def _label(run: Run) -> str:
    return run.controller + (f" N={run.horizon}" if run.horizon else "")


def _style(run: Run, horizons: list[int]) -> dict[str, Any]:
    styles = ["-", "--", ":", "-."]
    ls = "-"
    if run.horizon is not None and len(horizons) > 1 and run.horizon in horizons:
        ls = styles[horizons.index(run.horizon) % len(styles)]
    return {"color": COLORS[run.controller], "linestyle": ls, "linewidth": 1.3}


def write_figures(out_dir: Path, cases: list[Case], sims: dict[str, list]) -> list[str]:
    """Four PNGs per case (dpi 90); returns their file names."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names: list[str] = []
    for case in cases:
        runs = sims[case.name]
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
                a1.axvline(res.t_fine[i], color=COLORS[run.controller], alpha=0.25, lw=0.8)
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
        + f". NMPC solver: **{payload['solver']}**. Plant = the controllers' model, no wind. "
        f"Model S = diag{tuple(s['S'])}, F = diag{tuple(s['F'])} (1/s), u_max = {s['u_max']} "
        f"(m/s, rad/s) on every axis; LBSC alpha1 = {s['alpha1']}, alpha2 = {s['alpha2']}; "
        f"delta = {s['delta_s']} s; paper weights Q = diag{tuple(s['Q'])}, R = "
        f"diag{tuple(s['R'])}, Q_terminal = Q; obstacle lambda = {s['obstacle_lambda']}, "
        f"k = {s['obstacle_k']}. `lbsc` = saturate(h(x)); `nmpc` = P(x) without (1d); `lmpc` = "
        "P(x) with (1d) (the paper's proposal). Both MPCs fall back to saturate(h(x)) on any "
        "solver failure (counted under *fallbacks*).\n"
    )
    out.append("## Cases\n")
    for name, c in s["cases"].items():
        obs = "; ".join(
            f"sphere at {tuple(o['center'])} r = {o['radius']} m, r_s = {o['safety_radius']} m"
            for o in c["obstacles"]
        ) or "no obstacle"
        out.append(
            f"- **{name}** — {c['title']}: {c['duration_s']:.0f} s, start "
            f"{c['start_error_m']:.2f} m off the reference (x0 = "
            f"[{', '.join(f'{v:.2f}' for v in c['x0'][:4])}], at rest), {obs}; {c['weights']}."
        )
    out.append(
        "\nReference for every case: a 2 m circle about (0, 0, 1.5) m, period 20 s, CCW, "
        "tangent yaw, starting at (0, -2, 1.5) m.\n"
    )
    out.append("## Results\n")
    out.append(
        "| case | controller | N | RMSE m | max err m | final err m | yaw RMSE rad | "
        "min clearance m | max abs u | u_max viol. | fallbacks | (1d) infeasible / active | "
        "V rises | solve ms median / p99 | diverged |"
    )
    out.append("|" + "---|" * 15)
    for r in payload["rows"]:
        clear = ", ".join(_f(c, 2) for c in r["min_clearance_m"]) or "–"
        out.append(
            f"| {r['case']} | {r['controller']} | {_f(r['horizon'])} | {_f(r['rmse_m'])} | "
            f"{_f(r['max_err_m'])} | {_f(r['final_err_m'])} | {_f(r['yaw_rmse_rad'])} | "
            f"{clear} | {', '.join(_f(v, 2) for v in r['max_abs_u'])} | "
            f"{r['u_max_violations']} | {r['fallbacks']} | "
            f"{r['infeasible_1d_steps']} / {r['active_1d_steps']} | {r['v_increase_steps']} | "
            f"{_f(r['solve_ms_median'], 2)} / {_f(r['solve_ms_p99'], 2)} | "
            f"{_f(r['diverged'])} |"
        )
    out.append(
        "\n*min clearance*: least distance from the vehicle's centre to the obstacle's physical "
        "surface over the fine plant trajectory (negative = inside). *(1d) infeasible*: steps at "
        "which no input in the box |u_i| <= u_max satisfies the stability constraint "
        "(sum |g_i| u_max < g'h); *active*: steps where the NMPC's u_0 sits on it (margin ~ 0). "
        "*V rises*: control steps after which V(t_k+1) > V(t_k). Times are the solver's wall "
        "time per step on this machine.\n"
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
    any_holds = any(t["satisfied"] or t["zero_error_satisfied"] for t in
                    payload["theorem1"].values())
    if not any_holds:
        t0 = next(iter(payload["theorem1"].values()))
        lines.append(
            "\nCondition (2) fails in every case, and it fails even for a vehicle that starts "
            f"exactly on the reference (lhs {t0['zero_error_lhs']:.2f} > u_max "
            f"{t0['u_max']:.2f}): with sbar = ||S||_inf = {t0['terms']['sbar']:.0f} 1/s and "
            f"fbar = ||F^-1||_inf = {t0['terms']['fbar']:.2f} s, the reference speed alone "
            f"(etabar1 = {t0['terms']['etabar1']:.3f} m/s) gives sqrt2 fbar (sbar etabar1 + "
            "etabar2 + 2 sqrt2 etabar1^2) > 1, whatever alpha1, alpha2. So Theorem 1 gives no "
            "recursive-feasibility guarantee for the paper's own model and bound; the flights "
            "below converge anyway, and (1d) is indeed infeasible at some steps (table), where "
            "the MPC falls back to saturate(h).\n"
        )
    return "\n".join(lines) + "\n"


def _discussion(payload: dict[str, Any]) -> str:
    out = ["## Discussion\n"]
    rows = payload["rows"]
    ob_rows = _rows_of(payload, "obstacle")
    if ob_rows:
        out.append("### Obstacle case\n")
        cases = payload["settings"]["cases"]["obstacle"]
        ob = cases["obstacles"][0]
        for r in ob_rows:
            dist = r["min_center_distance_m"][0]
            where = (
                "inside the physical radius" if dist < ob["radius"]
                else "inside r_s" if dist < ob["safety_radius"] else "outside r_s"
            )
            out.append(
                f"- `{r['controller']}`: closest approach {dist:.2f} m from the obstacle centre "
                f"(clearance {r['min_clearance_m'][0]:+.2f} m to the {ob['radius']} m surface, "
                f"{where}); RMSE {r['rmse_m']:.3f} m, yaw RMSE {r['yaw_rmse_rad']:.3f} rad, "
                f"{r['fallbacks']} fallbacks, (1d) active on {r['active_1d_steps']} steps."
            )
        lb = _find(ob_rows, "lbsc", None)
        nm = _find(ob_rows, "nmpc", 20)
        lm = _find(ob_rows, "lmpc", 20)
        if lb and nm and lm:
            c_nm, c_lm = nm["min_clearance_m"][0], lm["min_clearance_m"][0]
            out.append("")
            if c_lm < c_nm - 0.05:
                out.append(
                    "The stability constraint works *against* obstacle avoidance here. (1d) "
                    "demands that V, a pure tracking measure, decrease at least as fast as under "
                    "h(x) at every step; the reference runs through the obstacle, so any "
                    "detour raises |z1| and |z2| and is cut short by the constraint, which is "
                    f"active on {lm['active_1d_steps']} of {lm['steps']} steps. The unconstrained "
                    f"NMPC keeps {c_nm:+.2f} m of clearance; the proposed `lmpc` "
                    f"{c_lm:+.2f} m, barely better than LBSC alone "
                    f"({lb['min_clearance_m'][0]:+.2f} m), which ignores the obstacle. The "
                    "paper's claim that the potential-field cost plus (1d) gives integrated "
                    "TT and OA did not reproduce with lambda = 50, k = 5: with (1d) the "
                    "potential can only bend the trajectory within the half-space (1d) leaves."
                )
            else:
                out.append(
                    f"`lmpc` keeps {c_lm:+.2f} m and `nmpc` {c_nm:+.2f} m of clearance: the "
                    "constraint did not prevent the avoidance in this run."
                )
            entered = [r["controller"] for r in ob_rows if r["entered_safety_radius"][0]]
            if entered:
                out.append(
                    f"\nThe potential is soft: {', '.join(entered)} entered the r_s = "
                    f"{ob['safety_radius']} m safety radius. Only clearance measured against the "
                    "physical radius says whether a flight was safe."
                )
            if lm["rmse_m"] < nm["rmse_m"]:
                out.append(
                    f"\nTracking: `lmpc` tracks better (RMSE {lm['rmse_m']:.3f} vs "
                    f"{nm['rmse_m']:.3f} m, yaw {lm['yaw_rmse_rad']:.3f} vs "
                    f"{nm['yaw_rmse_rad']:.3f} rad) — because it does not leave the reference "
                    "around the obstacle."
                )
        out.append("")
    sh_cases = [c for c in payload["settings"]["cases"] if c.startswith("short_horizon")]
    if sh_cases:
        out.append("### Short horizons (the stability constraint's job)\n")
        for cname in sh_cases:
            cr = _rows_of(payload, cname)
            weights = payload["settings"]["cases"][cname]["weights"]
            horizons = sorted({r["horizon"] for r in cr if r["horizon"] is not None})
            bad_nm = [n for n in horizons if (r := _find(cr, "nmpc", n)) and _bad(r)]
            bad_lm = [n for n in horizons if (r := _find(cr, "lmpc", n)) and _bad(r)]
            parts = []
            for n in horizons:
                a, b = _find(cr, "nmpc", n), _find(cr, "lmpc", n)
                if a and b:
                    parts.append(
                        f"N = {n}: nmpc final {a['final_err_m']:.2f} m / max "
                        f"{a['max_err_m']:.2f} m, lmpc final {b['final_err_m']:.2f} m / max "
                        f"{b['max_err_m']:.2f} m"
                    )
            verdict = (
                f"the unconstrained NMPC performs badly (final error > {BAD_FINAL_ERR_M} m or "
                f"diverged) at N = {bad_nm} while the constrained one "
                + ("converges at every N" if not bad_lm else f"also fails at N = {bad_lm}")
                if bad_nm
                else "no horizon makes the unconstrained NMPC fail; the constraint makes no "
                "stability difference here"
            )
            out.append(f"- **{cname}** ({weights}): {verdict}. " + "; ".join(parts) + ".")
        out.append(
            "\nWith the paper's weights (Q_terminal = Q) the unconstrained NMPC converged at "
            "every horizon tried (N = 3, 5, 10, start 3.7 m off with a 2.5 rad yaw error): the "
            "plant is open-loop stable and the position weight dominates even over 0.15 s, so "
            "no instability appears for (1d) to cure. It appears once the cost is myopic "
            "in a way the designer might plausibly choose — a heavy input weight without "
            "terminal cost, or velocity weights as large as the position weights without "
            "terminal cost: then the short-horizon NMPC lags the reference by metres, while "
            "the constrained NMPC converges at every N, because (1d) forces V to fall at "
            "least as fast as under h at each step. Part of that is the fallback: while h(x) "
            "is saturated at the far start, (1d) is often infeasible inside the input box "
            "(see *(1d) infeasible*), and those steps fly saturate(h(x)), i.e. LBSC. These "
            "variants were chosen after seeing the paper-weight runs; they are reported "
            "alongside them, not instead of them.\n"
        )
    mpc_rows = [r for r in rows if r["controller"] != "lbsc"]
    if mpc_rows:
        viol = sum(r["u_max_violations"] for r in mpc_rows)
        fb = sum(r["fallbacks"] for r in mpc_rows)
        med = [r["solve_ms_median"] for r in mpc_rows if r["solve_ms_median"] is not None]
        out.append("### Constraints and computation\n")
        out.append(
            f"Input-bound violations over all MPC runs: {viol}; fallbacks: {fb} "
            f"(reasons: {sorted({x for r in mpc_rows for x in r['fallback_reasons']}) or 'none'})."
            f" Solver `{payload['solver']}`: median step time "
            f"{min(med):.2f}–{max(med):.2f} ms across runs.\n"
        )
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
