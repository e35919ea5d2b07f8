"""The study's figures: four PNGs per case (top-down ENU path, tracking errors, Lyapunov value
V(t), inputs against u_max), drawn with matplotlib's Agg back-end."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from study.reproduce import Case, Run

COLORS = {"lbsc": "tab:green", "nmpc": "tab:orange", "lmpc": "tab:blue"}
#: Colour of the product-default lmpc (release + relax) in the figures.
DEFAULT_VARIANT_COLOR = "tab:purple"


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
    """Four PNGs per case (dpi 90): top-down, errors, Lyapunov value, inputs; returns their
    file names. A variant case draws its base case's runs too."""
    import matplotlib  # lazy: matplotlib (heavy) only when figures are drawn

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: after matplotlib.use("Agg"), a headless backend

    names: list[str] = []
    for case in cases:
        runs = (list(sims.get(case.base, [])) if case.base else []) + list(sims[case.name])
        horizons = sorted({r.horizon for r, _ in runs if r.horizon is not None})
        for kind, draw in (("topdown", _topdown), ("errors", _errors),
                           ("lyapunov", _lyapunov), ("inputs", _inputs)):
            fig = draw(plt, case, runs, horizons)
            names.append(_save(fig, out_dir, f"{case.name}_{kind}.png"))
    return names


def _topdown(plt: Any, case: Case, runs: list, horizons: list[int]) -> Any:
    """The flown paths over the reference, seen from above (ENU), with the obstacles."""
    t_ref = np.linspace(0.0, case.duration_s, 600)
    ref_p = case.reference.sample_many(t_ref).eta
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
    return fig


def _errors(plt: Any, case: Case, runs: list, horizons: list[int]) -> Any:
    """Position and yaw errors over time; faint lines where each run came closest to the
    first obstacle."""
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
    return fig


def _lyapunov(plt: Any, case: Case, runs: list, horizons: list[int]) -> Any:
    """V(t) on a log scale."""
    fig, ax = plt.subplots(figsize=(6.4, 3.4))
    for run, res in runs:
        ax.semilogy(res.t, np.maximum(res.V, 1e-12), label=_label(run),
                    **_style(run, horizons))
    ax.set_xlabel("t (s)")
    ax.set_ylabel("V = |z1|^2/2 + |z2|^2/2")
    ax.set_title(f"{case.name}: Lyapunov value V(t)", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, ncol=2)
    return fig


def _inputs(plt: Any, case: Case, runs: list, horizons: list[int]) -> Any:
    """The four inputs against +-u_max (short-horizon cases: lbsc and the shortest horizon
    only)."""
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
    return fig


def _save(fig: Any, out_dir: Path, name: str) -> str:
    fig.tight_layout()
    fig.savefig(out_dir / name, dpi=90)
    import matplotlib.pyplot as plt  # lazy: loaded by write_figures, which drew ``fig``

    plt.close(fig)
    return name
