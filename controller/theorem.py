"""Theorem 1 of the paper (recursive feasibility) evaluated as written, and a gain search.

    sqrt(2) * fbar * (sbar * l + etabar2 + 2 sqrt(2) l^2 + m) <= u_max
    fbar = ||F^-1||_inf,  sbar = ||S||_inf           (induced infinity norms: max row sum)
    l = etabar1 + ||z2(t0)||_2 + alpha1 ||z1(t0)||_2
    m = (alpha1 + alpha2) ||z2(t0)||_2 + (1 - alpha1^2) ||z1(t0)||_2

Choices where the letter is silent or garbled:
- Lemma 1 names etabar1, etabar2 as bounds "of eta_r and its derivatives". In (2), l bounds the
  vehicle's world velocity (eta_r_dot + z2 + alpha1 z1 = R v_b) and etabar2 stands where eta_r_ddot
  enters mu, so we use etabar1 = sup ||eta_r_dot||_inf and etabar2 = sup ||eta_r_ddot||_inf.
- u_max is a scalar in the paper; with per-axis bounds the smallest one is used (conservative).
- For alpha1 > 1 the term (1 - alpha1^2)||z1|| is negative and loosens (2). We evaluate (2) as
  written and report, beside it, the conservative variant with |1 - alpha1^2|.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from controller.lyapunov import LbscGains, tracking_errors
from controller.model import QuadModel
from controller.reference import LemmaBounds, RefSample


@dataclass(frozen=True)
class Theorem1Result:
    """Condition (2): ``lhs <= u_max``; ``margin = u_max - lhs`` (>= 0 means satisfied)."""

    lhs: float
    u_max: float
    margin: float
    satisfied: bool
    conservative_lhs: float
    conservative_satisfied: bool
    terms: dict[str, float] = field(default_factory=dict)

    def describe(self) -> str:
        """One line for humans."""
        verdict = (
            "holds" if self.satisfied else "does NOT hold (no recursive-feasibility guarantee)"
        )
        return (
            f"Theorem 1: {self.lhs:.3f} <= u_max {self.u_max:.3f}: {verdict}; "
            f"margin {self.margin:+.3f}"
        )


def theorem1_terms(
    model: QuadModel, gains: LbscGains, bounds: LemmaBounds, z1_norm: float, z2_norm: float
) -> Theorem1Result:
    """Condition (2) from the norms of the initial errors ||z1(t0)||_2, ||z2(t0)||_2."""
    fbar = float(np.linalg.norm(model.F_inv, ord=np.inf))
    sbar = float(np.linalg.norm(model.S, ord=np.inf))
    a1, a2 = gains.alpha1, gains.alpha2
    eb1, eb2 = bounds.eta_dot_sup, bounds.eta_ddot_sup
    l = eb1 + z2_norm + a1 * z1_norm
    m = (a1 + a2) * z2_norm + (1.0 - a1**2) * z1_norm
    m_cons = (a1 + a2) * z2_norm + abs(1.0 - a1**2) * z1_norm
    inner = sbar * l + eb2 + 2.0 * math.sqrt(2.0) * l**2
    lhs = math.sqrt(2.0) * fbar * (inner + m)
    lhs_cons = math.sqrt(2.0) * fbar * (inner + m_cons)
    u_max = float(np.min(model.u_max))
    return Theorem1Result(
        lhs=lhs,
        u_max=u_max,
        margin=u_max - lhs,
        satisfied=lhs <= u_max,
        conservative_lhs=lhs_cons,
        conservative_satisfied=lhs_cons <= u_max,
        terms={
            "fbar": fbar,
            "sbar": sbar,
            "etabar1": eb1,
            "etabar2": eb2,
            "z1_norm": z1_norm,
            "z2_norm": z2_norm,
            "l": l,
            "m": m,
            "sbar_l": sbar * l,
            "two_sqrt2_l2": 2.0 * math.sqrt(2.0) * l**2,
            "alpha1": a1,
            "alpha2": a2,
        },
    )


def theorem1_check(
    model: QuadModel, gains: LbscGains, bounds: LemmaBounds, x0: np.ndarray, ref0: RefSample
) -> Theorem1Result:
    """Condition (2) at the initial state ``x0`` against the reference sample ``ref0`` at t0."""
    z1, z2 = tracking_errors(x0, ref0, gains)
    return theorem1_terms(
        model, gains, bounds, float(np.linalg.norm(z1)), float(np.linalg.norm(z2))
    )


@dataclass(frozen=True)
class GainSearchResult:
    """Best (alpha1, alpha2) and the region-of-attraction radius it gives (m of ||z1(t0)||)."""

    alpha1: float
    alpha2: float
    roa_radius: float
    feasible: bool
    table: list[tuple[float, float, float]]  # (alpha1, alpha2, roa_radius) for every grid point


def roa_radius(
    model: QuadModel,
    gains: LbscGains,
    bounds: LemmaBounds,
    velocity_error: float = 0.0,
    r_max: float = 100.0,
) -> float:
    """Largest r such that (2) holds for every initial state with ||z1(t0)|| <= r and world
    velocity error ||eta_r_dot - R v_b|| <= ``velocity_error`` (worst case
    ||z2|| = velocity_error + alpha1 r). 0 if it fails even at r = 0."""

    def ok(r: float) -> bool:
        # (2) with the conservative |1 - alpha1^2| is increasing in r, so bisection is exact;
        # the as-written form is checked on the same grid for the reported figure.
        z2 = velocity_error + gains.alpha1 * r
        return theorem1_terms(model, gains, bounds, r, z2).conservative_satisfied

    if not ok(0.0):
        return 0.0
    lo, hi = 0.0, r_max
    if ok(hi):
        return hi
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if ok(mid):
            lo = mid
        else:
            hi = mid
    return lo


def search_gains(
    model: QuadModel,
    bounds: LemmaBounds,
    velocity_error: float = 0.0,
    alpha_grid: np.ndarray | None = None,
) -> GainSearchResult:
    """Remark 1: grid-search (alpha1, alpha2) satisfying (2) with the largest ROA radius."""
    grid = np.geomspace(0.05, 5.0, 25) if alpha_grid is None else np.asarray(alpha_grid)
    table: list[tuple[float, float, float]] = []
    best = (float(grid[0]), float(grid[0]), 0.0)
    for a1 in grid:
        for a2 in grid:
            r = roa_radius(model, LbscGains(float(a1), float(a2)), bounds, velocity_error)
            table.append((float(a1), float(a2), r))
            if r > best[2]:
                best = (float(a1), float(a2), r)
    return GainSearchResult(best[0], best[1], best[2], best[2] > 0.0, table)
