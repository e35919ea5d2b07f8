"""The NMPC's settings (``NmpcConfig``) and the closed sets its string options take.

Every option that takes one of a few names is a :class:`enum.StrEnum`: a member *is* its
``.value`` string, so mission files, campaign factors, summary.json and control.csv keep the
exact strings they always had, and ``NmpcConfig(solver="ipopt")`` still works (the string is
turned into the member, or refused with the allowed names). Pure data: nothing here imports
CasADi.

Stability constraint (1d) options (the paper as written is
``constraint_near_obstacles="enforce", infeasible_constraint="fallback"``):

* ``constraint_near_obstacles="release"`` (default): V measures tracking error only, so (1d)
  forbids leaving a reference that runs through an obstacle. While obstacle avoidance is
  *active* the row is dropped for that step (parameters g = 0, rhs = -1: the row reads
  0 >= -1, trivially and strictly satisfied - an interior-point QP needs a positive slack;
  no rebuild). Active means: the sigmoid potential J_oa / lambda = 1 / (1 + exp(-k d)) of some
  obstacle reaches ``release_potential`` at the measured position, at a position of the warm
  start (the previous predicted trajectory, shifted; on a cold start the rolled-out auxiliary
  law) or at a reference position over the horizon. Equivalently, one of those points lies
  within the release radius sqrt(r_s^2 + ln(1 / release_potential - 1) / k) of the obstacle
  (1.19 m for r_s = 0.8 m, k = 5, release_potential = 0.02). The test is re-evaluated every
  step, so (1d) re-engages on the first step at which the obstacle term is inactive: the
  OA -> TT switch the paper wants stabilised.
* ``infeasible_constraint="relax"`` (default): when h(x) lies outside the input box and
  g'h > c * sum_i |g_i| u_max_i (c = ``relax_fraction``; this includes every step on which no
  input in the box meets (1d), because max over the box of g'u is sum_i |g_i| u_max_i), the
  right-hand side g'h is replaced by c * sum_i |g_i| u_max_i: V must still decrease at
  c times the fastest rate the bounds allow, the row stays strictly feasible (c < 1), and the
  optimiser still runs (the obstacle cost stays in charge). The rule is continuous in g'h.
  Why c = 0.5 (measured): docs/controller.md. ``"fallback"`` keeps the paper's behaviour: on a
  step where (1d) is infeasible in the box (g'h > sum_i |g_i| u_max_i beyond ``margin_tol``)
  the solve is skipped and the certified fallback saturate(h(x)) is flown - which ignores the
  obstacles.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from controller.lyapunov import LbscGains
from controller.model import NU, NX

__all__ = [
    "DEFAULT_Q",
    "DEFAULT_R",
    "ConstraintNearObstacles",
    "HessianMode",
    "HpipmMode",
    "InfeasibleConstraint",
    "NmpcConfig",
    "QpSolver",
    "Solver",
    "values",
]


class Solver(StrEnum):
    """The NMPC back-end (``controller.solvers``)."""

    #: real-time iteration: one Gauss-Newton QP per step, compiled C
    FAST = "fast"
    #: the exact NLP, solved to convergence by IPOPT
    IPOPT = "ipopt"


class QpSolver(StrEnum):
    """The fast path's QP solver (native driver)."""

    #: HPIPM from the CasADi wheel
    HPIPM = "hpipm"
    #: the size-specialised Riccati interior point solver of ``controller.rti_riccati``
    RICCATI = "riccati"


class HessianMode(StrEnum):
    """How the fast path keeps the obstacle term's Hessian positive semi-definite
    (``controller.ocp``)."""

    PROJECT = "project"
    GAUSS_NEWTON = "gauss_newton"
    MIRROR = "mirror"


class HpipmMode(StrEnum):
    """HPIPM's preset of tolerances and algorithm choices."""

    SPEED_ABS = "speed_abs"
    SPEED = "speed"
    BALANCE = "balance"
    ROBUST = "robust"


class ConstraintNearObstacles(StrEnum):
    """What (1d) does while obstacle avoidance is active (module docstring)."""

    RELEASE = "release"
    ENFORCE = "enforce"


class InfeasibleConstraint(StrEnum):
    """What (1d) does when no input in the box meets it (module docstring)."""

    RELAX = "relax"
    FALLBACK = "fallback"


def values(kind: type[StrEnum]) -> tuple[str, ...]:
    """The strings an enum accepts, in declaration order (for messages and CLI choices)."""
    return tuple(m.value for m in kind)


DEFAULT_Q = (10.0, 10.0, 10.0, 1.0, 1.0, 1.0, 1.0, 1.0)
DEFAULT_R = (0.1, 0.1, 0.1, 0.1)

#: NmpcConfig fields that take an enum's names
_ENUM_FIELDS: dict[str, type[StrEnum]] = {
    "solver": Solver,
    "qp_solver": QpSolver,
    "hessian_mode": HessianMode,
    "hpipm_mode": HpipmMode,
    "constraint_near_obstacles": ConstraintNearObstacles,
    "infeasible_constraint": InfeasibleConstraint,
}


def _diag(
    value: float | Sequence[float] | None, n: int, name: str, strict: bool
) -> tuple[float, ...]:
    """A diagonal weight from a scalar or ``n`` entries: PD with ``strict``, else PSD."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise ValueError(f"{name} must be a scalar or {n} diagonal entries, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} has non-finite entries: {arr.tolist()}")
    if strict and np.any(arr <= 0):
        raise ValueError(
            f"{name} must be positive definite (all diagonal entries > 0): {arr.tolist()}"
        )
    if np.any(arr < 0):
        raise ValueError(f"{name} must be positive semidefinite (entries >= 0): {arr.tolist()}")
    return tuple(float(v) for v in arr)


def _non_negative_int(value: object) -> bool:
    return isinstance(value, int) and value >= 0


@dataclass(frozen=True)
class NmpcConfig:
    """NMPC settings. Times in s, weights dimensionless (SI units of the state/input).

    ``Q`` (8 diag) weights the state error, ``R`` (4 diag) the input, ``Q_terminal`` (default
    Q) the terminal error; ``obstacle_lambda``/``obstacle_k`` are the sigmoid's lambda and k
    (1/m^2); ``max_obstacles`` fixed parameter slots; ``max_neighbours`` per-stage moving-obstacle
    slots (:meth:`NmpcController.set_neighbours`); ``deadline_s`` per-step solve budget (None:
    no budget). Fast-path knobs: ``sqp_iterations`` (1 = real-time iteration),
    ``hessian_mode`` (PSD treatment of the obstacle Hessian), ``hpipm_mode``,
    ``hpipm_cond_stages`` (HPIPM partial condensing of the N stages into this many, native
    driver only; 0 = off), ``hpipm_mu0`` (HPIPM's initial barrier parameter; default 1e-2,
    chosen by measurement: 4.1 instead of 6.2 interior-point iterations per step on the bench
    loop and u closer to the exact QP solution, see docs/design.md; 0 = the mode's default),
    ``qp_solver`` (native driver: ``"riccati"``, the default, the size-specialised Riccati
    interior point solver of ``controller.rti_riccati``, ~2x faster per solve than
    ``"hpipm"``, the CasADi wheel's HPIPM; both use the ``hpipm_*`` iteration
    limit, tolerances and ``hpipm_mu0``), ``compile``
    (generate and compile C), ``native_driver`` (call the QP solver from C directly; False:
    HPIPM through ``casadi.conic``).
    ``bound_tol``: an input overshoot up to this is clipped, more is a violation;
    ``margin_tol``: relative tolerance on the stability margin.

    Stability constraint (1d) (the module docstring):
    ``constraint_near_obstacles``: ``"release"`` (default) drops (1d) on steps where obstacle
    avoidance is active (J_oa / lambda >= ``release_potential`` at the measured position, the
    warm-start prediction or the reference over the horizon), ``"enforce"`` imposes it always
    (the paper). ``release_potential`` in (0, 1), default 0.02.
    ``obstacle_margin`` (m, >= 0, default 0): every obstacle's r_s is widened by this in the
    cost and in the release test (the physical radius and the caller's Obstacle are
    untouched): room for the model's own position error over the horizon, which
    ``gcs identify`` measures on the identification flight.
    ``infeasible_constraint``: ``"relax"`` (default) replaces g'h by ``relax_fraction`` *
    sum_i |g_i| u_max_i when h(x) is outside the box and g'h exceeds that (so whenever (1d)
    has no solution in the box), ``"fallback"`` flies saturate(h(x)) when (1d) is infeasible
    (the paper). ``relax_fraction`` in (0, 1), default 0.5 (why: module docstring).
    """

    N: int = 20
    delta: float = 0.05
    Q: tuple[float, ...] = DEFAULT_Q
    R: tuple[float, ...] = DEFAULT_R
    Q_terminal: tuple[float, ...] | None = None
    gains: LbscGains = field(default_factory=LbscGains)
    obstacle_lambda: float = 50.0
    obstacle_k: float = 5.0
    stability_constraint: bool = True
    obstacle_cost: bool = True
    solver: Solver = Solver.FAST
    rk4_substeps: int = 1
    max_obstacles: int = 4
    max_neighbours: int = 0
    deadline_s: float | None = None
    sqp_iterations: int = 1
    hessian_mode: HessianMode = HessianMode.PROJECT
    hpipm_mode: HpipmMode = HpipmMode.SPEED
    hpipm_cond_stages: int = 0
    hpipm_mu0: float = 1e-2
    qp_solver: QpSolver = QpSolver.RICCATI
    compile: bool = True
    native_driver: bool = True
    bound_tol: float = 1e-7
    margin_tol: float = 1e-6
    constraint_near_obstacles: ConstraintNearObstacles = ConstraintNearObstacles.RELEASE
    release_potential: float = 0.02
    obstacle_margin: float = 0.0
    infeasible_constraint: InfeasibleConstraint = InfeasibleConstraint.RELAX
    relax_fraction: float = 0.5

    def __post_init__(self) -> None:
        self._coerce_names()
        if not isinstance(self.N, int | np.integer) or self.N < 1:
            raise ValueError(f"horizon N must be an integer >= 1, got {self.N!r}")
        if not (math.isfinite(self.delta) and self.delta > 0):
            raise ValueError(f"sampling period delta must be > 0 s, got {self.delta!r}")
        object.__setattr__(self, "N", int(self.N))
        object.__setattr__(self, "Q", _diag(self.Q, NX, "Q", strict=False))
        object.__setattr__(self, "R", _diag(self.R, NU, "R", strict=True))
        qf = self.Q if self.Q_terminal is None else self.Q_terminal
        object.__setattr__(self, "Q_terminal", _diag(qf, NX, "Q_terminal", strict=False))
        if not (self.obstacle_lambda >= 0 and math.isfinite(self.obstacle_lambda)):
            raise ValueError(f"obstacle_lambda must be >= 0, got {self.obstacle_lambda!r}")
        if not (self.obstacle_k > 0 and math.isfinite(self.obstacle_k)):
            raise ValueError(f"obstacle_k must be > 0 (1/m^2), got {self.obstacle_k!r}")
        if self.deadline_s is not None and not self.deadline_s > 0:
            raise ValueError(f"deadline_s must be > 0 s or None, got {self.deadline_s!r}")
        self._check_counts()
        self._check_fractions()

    def _coerce_names(self) -> None:
        """Each named option as its enum member; an unknown name is refused with the list."""
        for name, kind in _ENUM_FIELDS.items():
            value = getattr(self, name)
            try:
                object.__setattr__(self, name, kind(value))
            except ValueError:
                raise ValueError(f"{name} must be one of {values(kind)}, got {value!r}") from None

    def _check_counts(self) -> None:
        """The integer options: sub-steps, slots, iterations, condensing stages."""
        if not (isinstance(self.rk4_substeps, int) and self.rk4_substeps >= 1):
            raise ValueError(f"rk4_substeps must be an integer >= 1, got {self.rk4_substeps!r}")
        if not _non_negative_int(self.max_obstacles):
            raise ValueError(f"max_obstacles must be an integer >= 0, got {self.max_obstacles!r}")
        if not _non_negative_int(self.max_neighbours):
            raise ValueError(
                f"max_neighbours must be an integer >= 0, got {self.max_neighbours!r}"
            )
        if not (isinstance(self.sqp_iterations, int) and self.sqp_iterations >= 1):
            raise ValueError(f"sqp_iterations must be an integer >= 1, got {self.sqp_iterations!r}")
        if not _non_negative_int(self.hpipm_cond_stages):
            raise ValueError(
                f"hpipm_cond_stages must be an integer >= 0 (0: no partial condensing), "
                f"got {self.hpipm_cond_stages!r}"
            )

    def _check_fractions(self) -> None:
        """Tolerances, the barrier start, the release potential, the margin, relax_fraction."""
        if not (math.isfinite(self.hpipm_mu0) and self.hpipm_mu0 >= 0):
            raise ValueError(
                f"hpipm_mu0 must be >= 0 (0: HPIPM's default for the mode), got {self.hpipm_mu0!r}"
            )
        if not self.bound_tol >= 0 or not self.margin_tol >= 0:
            raise ValueError("bound_tol and margin_tol must be >= 0")
        if not (0.0 < self.release_potential < 1.0):
            raise ValueError(
                f"release_potential must be in (0, 1) (a fraction of lambda), "
                f"got {self.release_potential!r}"
            )
        if not (math.isfinite(self.obstacle_margin) and self.obstacle_margin >= 0.0):
            raise ValueError(f"obstacle_margin must be >= 0 m, got {self.obstacle_margin!r}")
        if not (0.0 < self.relax_fraction < 1.0):
            raise ValueError(
                f"relax_fraction must be in (0, 1) (strictly below 1 keeps the relaxed row "
                f"strictly feasible), got {self.relax_fraction!r}"
            )
