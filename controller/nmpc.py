"""The paper's Lyapunov-constrained NMPC (problem P(x)) with a certified fallback.

``NmpcController.step(x, t, reference, ref_batch=None, wind_enu=None)`` solves P(x) at the
measured state ``x`` (paper frame, ENU/FLU, 8,) and time ``t`` (s) (optionally with the
reference the caller already sampled over the horizon, and a known wind, ENU m/s) and returns a
``StepRecord`` (``controller.step``) whose ``u`` (4,) always satisfies
``|u_i| <= u_max_i``. Whenever the solver fails, returns non-finite numbers, violates the input
bounds or the stability constraint (1d) beyond a small tolerance, or misses the deadline, the
step returns the certified fallback ``saturate(h(x), u_max)`` (the paper's auxiliary law) and
says why in ``fallback_reason``.

The problem is built once (``controller.ocp``); the back-end (``controller.solvers``) is chosen
by ``NmpcConfig.solver``: ``"ipopt"`` (exact NLP, converged) or ``"fast"`` (real-time iteration,
Gauss-Newton QP, the Riccati interior point solver of ``controller.rti_riccati`` or HPIPM,
generated and compiled C, cached on disk by
``controller.codegen_cache``). With the Riccati driver the arithmetic around the solve is in the
same compiled library (``NativeRiccati.prepare``: x, the reference rows and the wind into p;
h(x), g, V, g'h and the box's best g'u; ``NativeRiccati.checks``: the fallback checks' data on
the solution), compared here with the same tolerances; other back-ends use the equivalent
numpy path. A step never rebuilds: the state, the reference over the
horizon, the obstacle slots and the stability-constraint data are parameters.

Stability constraint (1d): ``NmpcConfig.constraint_near_obstacles`` (release it while
obstacle avoidance is active, or enforce it) and ``NmpcConfig.infeasible_constraint`` (relax its
right-hand side, or fly the fallback, when no input in the box meets it); the rules are stated
in ``controller.nmpc_config``.

``StepRecord.constraint`` (``controller.step.ConstraintMode``) says what the step imposed:
``enforced`` (1d) as in the paper, ``released``, ``relaxed``, or ``off``
(``stability_constraint=False``, or no problem solved). ``StepRecord.margin`` is always
g'(u - h) against the true h(x): it is negative on relaxed steps and may be on released ones. A
relaxed step is not a fallback.

Known wind (``wind_enu``, ENU m/s, e.g. from an estimator): the prediction model is
v_b_dot = S (v_b - R(psi)' [w, 0]) + F u (``controller.ocp``), the auxiliary law becomes the
wind-compensated h_w = h + F^-1 S R(psi)' [w, 0] (``controller.step.auxiliary_terms``), and h_w
is used everywhere h is: (1d)'s right-hand side g'h_w, the relax rule, the certified fallback
saturate(h_w), the rolled-out warm start and the margin. g is unchanged (the wind does not
multiply u). None or zeros: exactly the calm problem.

Warm start: the first step (and the step after a failed solve) starts from the auxiliary law
rolled out through the model (u_k = saturate(h(x_k)) along the horizon); later steps shift the
previous solution by the elapsed number of periods and repeat its last block.

Choices (documented here because the paper is silent):
* Yaw error: the reference yaw over the horizon (continuous, unwrapped) is shifted by the
  multiple of 2 pi that puts psi_r(t) nearest the measured (wrapped) yaw, so the quadratic cost
  sees the wrapped error and stays smooth; z1 in V and h(x) is wrapped by ``controller.lyapunov``.
* Cost quadrature: stage terms times delta (rectangle rule on the sampling grid), terminal
  term ``|x_N - x_r,N|^2_Qf`` not scaled (acados convention).
* RK4 sub-steps: default 1. With delta = 0.05 s and the fastest model pole at 5 1/s
  (yaw-rate loop, |lambda| delta = 0.25) one RK4 step has a local error ~ (0.25)^5 / 120 ~ 2e-5
  relative, far below the model mismatch of any real vehicle (the tests check the predicted
  trajectory against a 16-sub-step integration to 1e-4). Measured on the benchmark loop,
  2 sub-steps change the closed-loop cost by 0.004 % (2230.84 -> 2230.93) and cost ~15 %
  more QP-data time; they only buy accuracy nobody can use.
* A non-finite measured state gives the zero command (hold still) flagged ``non-finite state``:
  h(x) is not defined there.
"""

from __future__ import annotations

import ctypes
import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import replace

import numpy as np

from controller.model import NU, NX, QuadModel
from controller.nmpc_config import (
    ConstraintNearObstacles,
    InfeasibleConstraint,
    NmpcConfig,
    Solver,
)
from controller.obstacles import Obstacle, ObstacleShape
from controller.ocp import NWIND, Ocp, make_spec, neighbour_slots, obstacle_slots
from controller.reference import RefBatch, Reference
from controller.rti_riccati import NativeRiccati
from controller.solvers import (
    BackendInfo,
    IpoptBackend,
    RtiBackend,
    RtiOptions,
    SolveResult,
    backend_info,
)
from controller.step import (
    ConstraintMode,
    LawConstants,
    StepRecord,
    auxiliary_terms,
    lbsc_rollout,
)

__all__ = [
    "ConstraintMode",
    "NmpcConfig",
    "NmpcController",
    "StepRecord",
    "lbsc_rollout",
]


def _wind_vector(wind_enu: np.ndarray | Sequence[float] | None) -> np.ndarray | None:
    """The wind as a finite (3,) array, or None for calm (None or all zeros)."""
    if wind_enu is None:
        return None
    w = np.asarray(wind_enu, dtype=float).reshape(-1)
    if w.shape != (NWIND,) or not np.all(np.isfinite(w)):
        raise ValueError(f"wind_enu must be 3 finite numbers (ENU m/s), got {wind_enu!r}")
    return w if np.any(w) else None


log = logging.getLogger("controller.nmpc")

#: The released row: 0' u0 >= -1 (strictly satisfied, so an interior point keeps a slack of 1).
RELEASED_RHS = -1.0


#: Where the neighbours are over a step's horizon: stage times (N,) s -> centres (n, N, 3) m.
NeighbourSource = Callable[[np.ndarray], np.ndarray] | np.ndarray


class NmpcController:
    """The paper's NMPC. Build once (compiles on the first use of a structure), then ``step``."""

    def __init__(
        self, model: QuadModel, config: NmpcConfig | None = None,
        obstacles: Sequence[Obstacle] = (),
    ) -> None:
        self.model = model
        self.config = config = config or NmpcConfig()
        self.spec = make_spec(
            model, N=config.N, delta=config.delta, Q=config.Q, R=config.R,
            Q_terminal=config.Q_terminal, rk4_substeps=config.rk4_substeps,
            max_obstacles=config.max_obstacles, obstacle_k=config.obstacle_k,
            stability_constraint=config.stability_constraint, obstacle_cost=config.obstacle_cost,
            max_neighbours=config.max_neighbours,
        )
        t0 = time.perf_counter()
        self.ocp = Ocp(self.spec)
        if config.solver == Solver.IPOPT:
            self.backend: IpoptBackend | RtiBackend = IpoptBackend(self.ocp, config.deadline_s)
        else:
            self.backend = RtiBackend(
                self.ocp,
                RtiOptions(
                    sqp_iterations=config.sqp_iterations, hessian_mode=config.hessian_mode,
                    hpipm_mode=config.hpipm_mode, compile=config.compile,
                    native=config.native_driver, hpipm_cond_stages=config.hpipm_cond_stages,
                    hpipm_mu0=config.hpipm_mu0, qp_solver=config.qp_solver,
                ),
            )
        self.build_s = time.perf_counter() - t0
        log.info("NMPC (%s, N=%d) built in %.2f s: %s", config.solver, config.N, self.build_s,
                 self.backend_info.describe())
        offsets = self.ocp.param_offsets()
        self._off_wind, self._off_g = offsets["wind"], offsets["g"]
        self._off_obs = offsets["obstacles"]
        self._off_nbr = offsets["neighbours"]
        #: the parameter vector p, filled in place every step (layout: ``controller.ocp``)
        self._p = np.zeros(self.spec.np_)
        self._p_xref = self._p[NX : NX + (config.N + 1) * NX].reshape(config.N + 1, NX)
        self._ref_offsets = config.delta * np.arange(config.N + 1)
        self._t_buf, self._t_dev = np.empty(config.N + 1), np.empty(config.N + 1)
        self._law = LawConstants.of(model, config.gains)
        self._neg_u_max = -model.u_max
        # the Riccati driver also does the per-step arithmetic around the solve (reference
        # rows, h, g, V, the fallback checks' data); other back-ends use the numpy path
        native = getattr(self.backend, "native", None)
        self._nat: NativeRiccati | None = native if isinstance(native, NativeRiccati) else None
        if self._nat is not None:
            self._nat.set_aux(self._law.flat())
            self._p_ptr = self._p.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
        self._obstacle_block = np.zeros(0)
        self.set_obstacles(obstacles)
        self._neighbour_source: NeighbourSource | None = None
        self._neighbour_radius = 1.0
        self._neighbour_shape = ObstacleShape.SPHERE
        self._neighbour_lambda: float | None = None
        self._neighbour_positions: np.ndarray | None = None
        self._p[self._off_nbr :] = neighbour_slots(None, config.max_neighbours, config.N, 1.0, 0.0)
        self.fallback_count = 0
        self.last_solve: SolveResult | None = None
        self.reset()

    # ---------------------------------------------------------------- public API
    @property
    def obstacles(self) -> tuple[Obstacle, ...]:
        return self._obstacles

    @property
    def backend_info(self) -> BackendInfo:
        """The solver back-end this controller runs and where its compiled code is cached."""
        return backend_info(self.backend)

    @property
    def reference_offsets(self) -> np.ndarray:
        """Times (s, (N+1,)) after t at which ``step`` needs the reference: delta * arange(N+1).
        ``ref_batch = reference.sample_many(t + ctrl.reference_offsets)``."""
        return self._ref_offsets.copy()

    def set_obstacles(self, obstacles: Sequence[Obstacle]) -> None:
        """Replace the obstacle set (at most ``max_obstacles``); no rebuild. The cost and the
        release test use each r_s widened by ``config.obstacle_margin``."""
        cfg = self.config
        lam = cfg.obstacle_lambda if cfg.obstacle_cost else 0.0
        widened = [
            replace(ob, safety_radius=ob.safety_radius + cfg.obstacle_margin) for ob in obstacles
        ]
        self._obstacle_block = obstacle_slots(widened, cfg.max_obstacles, lam)
        self._p[self._off_obs : self._off_obs + self._obstacle_block.size] = self._obstacle_block
        self._obstacles = tuple(obstacles)
        # release test data: centres (M, 3), axis masks (M, 3) (z ignored for a cylinder) and
        # squared release radii r_s^2 + ln(1/rp - 1)/k (J_oa/lambda >= rp inside them)
        active = [ob for ob in widened if lam > 0]
        self._release_centres = np.array([ob.center for ob in active], dtype=float).reshape(-1, 3)
        self._release_masks = np.array(
            [[1.0, 1.0, 0.0 if ob.shape == ObstacleShape.CYLINDER else 1.0] for ob in active]
        ).reshape(-1, 3)
        shift = math.log(1.0 / cfg.release_potential - 1.0) / cfg.obstacle_k
        self._release_rho2 = np.array([ob.safety_radius**2 + shift for ob in active])

    def set_neighbours(
        self, source: NeighbourSource | None, radius: float = 1.0,
        shape: ObstacleShape | str = ObstacleShape.SPHERE,
        lam: float | None = None,
    ) -> None:
        """Moving obstacles (the other vehicles of a fleet), at most ``max_neighbours``: each
        step calls ``source(ts)`` with its stage times ts = t + k delta (s, (N,)) and gets
        (n, N, 3) ENU m centres (this controller's frame; a non-finite row = unknown at that
        stage: inactive), each a ``shape`` ("sphere"; "cylinder": vertical, horizontal
        distance only) of safety radius ``radius`` (m) with weight ``lam`` (None: the
        obstacles' lambda) and the obstacles' k. ``source`` may also be a fixed (n, N, 3)
        array. None: no neighbours."""
        if source is not None and self.config.max_neighbours == 0:
            raise ValueError("this controller has max_neighbours=0 (no neighbour slots)")
        if not (math.isfinite(radius) and radius > 0):
            raise ValueError(f"neighbour radius must be > 0 m, got {radius!r}")
        try:
            shape = ObstacleShape(shape)
        except ValueError:
            raise ValueError(
                f"neighbour shape must be 'sphere' or 'cylinder', got {shape!r}"
            ) from None
        if lam is not None and not (math.isfinite(lam) and lam >= 0):
            raise ValueError(f"neighbour lambda must be >= 0, got {lam!r}")
        self._neighbour_shape = shape
        self._neighbour_lambda = lam
        self._neighbour_source = source
        self._neighbour_radius = float(radius)

    @property
    def neighbour_positions(self) -> np.ndarray | None:
        """The neighbour centres (n, N, 3) the last step used, or None."""
        return self._neighbour_positions

    def _neighbour_lam(self) -> float:
        cfg = self.config
        lam = self._neighbour_lambda if self._neighbour_lambda is not None else cfg.obstacle_lambda
        return lam if cfg.obstacle_cost else 0.0

    def _fill_neighbours(self, t: float) -> None:
        """Ask the neighbour source for this step's stage times; write the block into p."""
        cfg = self.config
        src = self._neighbour_source
        if cfg.max_neighbours == 0:
            return
        pos = None
        if src is not None:
            ts = t + self._ref_offsets[: cfg.N]
            pos = src(ts) if callable(src) else src
            pos = None if pos is None else np.asarray(pos, dtype=float).reshape(-1, cfg.N, 3)
            if pos is not None and pos.shape[0] == 0:
                pos = None
        self._neighbour_positions = pos
        self._p[self._off_nbr :] = neighbour_slots(
            pos, cfg.max_neighbours, cfg.N, self._neighbour_radius, self._neighbour_lam(),
            self._neighbour_shape,
        )

    def reset(self) -> None:
        """Forget the warm start (the next step starts from the rolled-out auxiliary law)."""
        self._w_prev: np.ndarray | None = None
        self._t_prev: float | None = None

    def step(
        self, x: np.ndarray, t: float, reference: Reference, ref_batch: RefBatch | None = None,
        wind_enu: np.ndarray | Sequence[float] | None = None,
    ) -> StepRecord:
        """Solve P(x) at the measured state x (8,) and time t (s); see the module docstring.

        ``ref_batch`` (optional): the reference the caller already sampled at
        ``t + delta * arange(N + 1)`` (``reference.sample_many`` of exactly those times; checked);
        when given, ``reference`` is only used for a cold warm start or a fallback prediction.
        ``wind_enu`` (optional, (3,) ENU m/s, None = calm): a known wind; the prediction model
        becomes v_b_dot = S (v_b - R(psi)' [w, 0]) + F u and h(x) compensates it
        (``controller.step.auxiliary_terms``)."""
        x = np.asarray(x, dtype=float).reshape(-1)
        if x.shape != (NX,):
            raise ValueError(f"state must have 8 entries [x, y, z, psi, u, v, w, r], got {x.shape}")
        wind = _wind_vector(wind_enu)
        # a finite sum proves every entry finite; only otherwise look entry by entry
        finite = math.isfinite(float(x.sum())) or bool(np.isfinite(x).all())
        if not (finite and math.isfinite(t)):
            return self._nonfinite_record(x, t)

        if ref_batch is None:
            batch = reference.sample_many(t + self._ref_offsets)
        else:
            batch = self._checked_batch(ref_batch, t)
        x_ref, h, g, V, g_h, box_best, h_saturated = self._prepare(x, batch, wind)
        p = self._p
        u_max = self.model.u_max

        w0 = self._warm_start(x, t, reference, wind)
        self._fill_neighbours(t)
        mode, g_row, rhs_row = self._constraint_row(x, x_ref, w0, g, g_h, h_saturated, box_best)
        p[self._off_g : self._off_g + NU] = g_row
        p[self._off_g + NU] = rhs_row
        if mode is None:  # "fallback": no input in the box meets (1d); do not solve
            res = SolveResult(w0, "skipped: (1d) infeasible in the input box", False, 0, 0.0,
                              float("nan"))
            reason = "stability constraint infeasible in the input box"
            mode = ConstraintMode.ENFORCED
        else:
            res = self.backend.solve(w0, p)
            reason = self._check(res, g_row, rhs_row, u_max)

        self.last_solve = res
        if reason:
            u, pred_x, pred_u, cost = self._fly_fallback(x, t, reference, wind, h, res, reason)
        else:
            u, pred_x, pred_u, cost = self._fly_solution(x, t, res)
        margin = float(g @ (u - h))
        return StepRecord(
            t=float(t), u=u, h=h, h_saturated=h_saturated,
            status=res.status, iterations=res.iterations, solve_ms=res.solve_s * 1e3,
            cost=cost, V=V, margin=margin, fallback=bool(reason), fallback_reason=reason,
            predicted_states=pred_x, predicted_inputs=pred_u, constraint=mode,
        )

    def _prepare(
        self, x: np.ndarray, batch: RefBatch, wind: np.ndarray | None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float, float, bool]:
        """Write the step's state, reference rows and wind into the parameter vector p and
        compute the auxiliary law's terms at x: (x_ref, h, g, V, g'h, box_best, h_saturated),
        x_ref the reference rows (N + 1, 8) as written into p, h(x) (4,) (wind-compensated),
        g (4,) the gradient of V along u, ``box_best`` = sum_i |g_i| u_max_i (the maximum over
        the input box of g'u), ``h_saturated``: some |h_i| > u_max_i. The native driver does it
        in one C call, other back-ends with the equivalent numpy code."""
        nat = self._nat
        if nat is not None:  # one C call: p's x, reference rows and wind; h, g, V, ...
            ai = nat.aux_in
            ai[0:NX] = x
            ai[NX : NX + NWIND] = 0.0 if wind is None else wind
            ai[NX + NWIND :] = batch.eta_ddot[0]
            np.copyto(nat.eta, batch.eta)
            np.copyto(nat.eta_dot, batch.eta_dot)
            nat.prepare(self._p_ptr)
            out = nat.aux_out
            h, g = out[0:NU].copy(), out[NU : 2 * NU].copy()
            V, g_h, box_best, h_out = out[2 * NU :].tolist()
            return self._p_xref, h, g, V, g_h, box_best, h_out != 0.0
        u_max = self.model.u_max
        p = self._p
        x_ref = self._fill_reference(batch, x)
        h, g, V = auxiliary_terms(x, batch.eta[0], batch.eta_dot[0], batch.eta_ddot[0],
                                  self._law, wind)
        g_h = float(g @ h)
        box_best = float(np.abs(g) @ u_max)  # max over the box of g'u
        h_saturated = bool((np.abs(h) > u_max).any())
        p[0:NX] = x
        p[self._off_wind : self._off_wind + NWIND] = 0.0 if wind is None else wind
        return x_ref, h, g, V, g_h, box_best, h_saturated

    def _fly_solution(
        self, x: np.ndarray, t: float, res: SolveResult,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """(u, predicted states (N + 1, 8), predicted inputs (N, 4), cost) of a usable
        solution; it becomes the next step's warm start."""
        N = self.config.N
        body = res.w.reshape(N, NU + NX)
        # remove overshoots <= bound_tol (np.clip's result, without its call overhead)
        pred_u = np.minimum(np.maximum(body[:, :NU], self._neg_u_max), self.model.u_max)
        pred_x = np.empty((N + 1, NX))
        pred_x[0] = x
        pred_x[1:] = body[:, NU:]
        self._w_prev = res.w  # the back-end's own array (never written again)
        self._t_prev = t
        return pred_u[0].copy(), pred_x, pred_u, res.cost

    def _fly_fallback(
        self, x: np.ndarray, t: float, reference: Reference, wind: np.ndarray | None,
        h: np.ndarray, res: SolveResult, reason: str,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """(u, predicted states, predicted inputs, cost) of the certified fallback
        u = saturate(h(x), u_max), counted; the prediction is the auxiliary law's roll-out.
        A late (``deadline``) but finite solution is kept as the next warm start."""
        self.fallback_count += 1
        h_sat = np.minimum(np.maximum(h, self._neg_u_max), self.model.u_max)  # saturate(h)
        pred_x, pred_u = self._fallback_prediction(x, t, reference, h_sat, wind)
        # a late but valid solution still makes a good warm start; a failed one does not
        keep = reason == "deadline" and np.all(np.isfinite(res.w))
        self._w_prev = res.w.copy() if keep else None
        self._t_prev = t if keep else None
        cost = self.backend.cost(self.spec.join(pred_x[1:], pred_u), self._p)
        return h_sat, pred_x, pred_u, cost

    def _checked_batch(self, batch: RefBatch, t: float) -> RefBatch:
        """The caller's batch, if it is the reference at t + delta * arange(N + 1)."""
        ts = batch.t
        if type(ts) is not np.ndarray or ts.dtype != np.float64 or ts.ndim != 1:
            ts = np.asarray(ts, dtype=float).reshape(-1)
        want = np.add(self._ref_offsets, t, out=self._t_buf)  # t + delta k, in place
        if ts.shape != want.shape or np.shape(batch.eta) != (want.size, 4):
            raise ValueError(
                f"ref_batch must hold the reference at the N + 1 = {want.size} times "
                f"t + delta * k, got {ts.size} rows"
            )
        dev = np.abs(np.subtract(ts, want, out=self._t_dev), out=self._t_dev)
        if not float(dev.max()) <= 1e-9 * max(1.0, abs(t)):
            raise ValueError(
                f"ref_batch times {ts[0]:.6f}..{ts[-1]:.6f} s are not t + delta * k for "
                f"t = {t:.6f} s, delta = {self.config.delta} s"
            )
        return batch

    def _fill_reference(self, batch: RefBatch, x: np.ndarray) -> np.ndarray:
        """Write the reference rows [eta_r, R(psi_r)' eta_r_dot] (N+1, 8) into p, the yaw moved
        to the measured branch (as ``controller.ocp.shift_yaw_branch``); returns that view."""
        xr = self._p_xref
        eta, ed = batch.eta, batch.eta_dot
        psi = eta[:, 3]
        c, s = np.cos(psi), np.sin(psi)
        xr[:, 0:4] = eta
        xr[:, 4] = c * ed[:, 0] + s * ed[:, 1]
        xr[:, 5] = -s * ed[:, 0] + c * ed[:, 1]
        xr[:, 6:8] = ed[:, 2:4]
        turns = np.round((x[3] - xr[0, 3]) / (2.0 * np.pi))
        xr[:, 3] += 2.0 * np.pi * turns
        return xr

    def obstacle_avoidance_active(self, x: np.ndarray, x_ref: np.ndarray, w0: np.ndarray) -> bool:
        """The release rule: True if some obstacle's J_oa / lambda reaches ``release_potential``
        at the measured position x[:3], at a position of the warm start w0 (12 N,) or at a
        reference position x_ref[:, :3] (rows over the horizon); or if a neighbour's sphere
        (``set_neighbours``) does so at the warm start's or the reference's position of the
        same stage."""
        cfg = self.config
        body = np.asarray(w0).reshape(cfg.N, NU + NX)
        nbr = self._neighbour_positions
        if nbr is not None and self._neighbour_lam() > 0:
            shift = math.log(1.0 / cfg.release_potential - 1.0) / cfg.obstacle_k
            rho2 = self._neighbour_radius**2 + shift
            vertical = 0.0 if self._neighbour_shape == ObstacleShape.CYLINDER else 1.0
            mask = np.array([1.0, 1.0, vertical])
            own = np.vstack([x[None, 0:3], body[: cfg.N - 1, NU : NU + 3]])  # stage 0..N-1
            for pts in (own, x_ref[: cfg.N, 0:3]):
                off = (nbr - pts[None, :, :]) * mask
                d2 = np.einsum("jki,jki->jk", off, off)
                if np.any(np.isfinite(d2)) and np.nanmin(d2) <= rho2:
                    return True
        if not len(self._release_rho2):
            return False
        pts = np.vstack([x[None, 0:3], body[:, NU : NU + 3], x_ref[:, 0:3]])  # (2N + 2, 3)
        off = (pts[None, :, :] - self._release_centres[:, None, :]) * self._release_masks[:, None]
        d2 = np.einsum("mij,mij->mi", off, off)  # (M, 2N + 2) squared masked distances
        return bool((d2.min(axis=1) <= self._release_rho2).any())

    # ---------------------------------------------------------------- internals
    def _constraint_row(
        self, x: np.ndarray, x_ref: np.ndarray, w0: np.ndarray, g: np.ndarray, g_h: float,
        h_saturated: bool, box_best: float,
    ) -> tuple[ConstraintMode | None, np.ndarray, float]:
        """(mode, g_row, rhs_row) of the row g_row' u0 >= rhs_row for this step; mode None when
        (1d) has no solution in the box under ``infeasible_constraint="fallback"`` (the caller
        skips the solve). ``h_saturated``: some |h_i| > u_max_i; ``box_best``:
        sum_i |g_i| u_max_i, the maximum over the box of g'u."""
        cfg = self.config
        if not cfg.stability_constraint:
            return ConstraintMode.OFF, g, g_h
        if (
            cfg.constraint_near_obstacles == ConstraintNearObstacles.RELEASE
            and self.obstacle_avoidance_active(x, x_ref, w0)
        ):
            return ConstraintMode.RELEASED, np.zeros(NU), RELEASED_RHS
        if cfg.infeasible_constraint == InfeasibleConstraint.RELAX:
            relaxed_rhs = cfg.relax_fraction * box_best
            if g_h > relaxed_rhs and h_saturated:
                return ConstraintMode.RELAXED, g, relaxed_rhs
        elif g_h - box_best > cfg.margin_tol * max(1.0, abs(g_h), box_best):
            return None, g, g_h
        return ConstraintMode.ENFORCED, g, g_h

    def _check(self, res: SolveResult, g_row: np.ndarray, rhs_row: float,
               u_max: np.ndarray) -> str:
        """'' if the solution is usable, else the fallback reason (the stability row is the
        one the step imposed: g_row' u0 >= rhs_row)."""
        cfg = self.config
        if cfg.deadline_s is not None and res.solve_s > cfg.deadline_s:
            return "deadline"
        if not res.success:
            return f"solver failed ({res.status})"
        if self._nat is not None and self.backend.native is self._nat:
            # the same checks on the driver's copy of w and p, computed in C
            finite, excess, margin, box = self._nat.checks().tolist()
            if not finite:
                return "non-finite solution"
            if excess > cfg.bound_tol:
                return f"input bound violated by {excess:.3g}"
            if cfg.stability_constraint:
                tol = cfg.margin_tol * max(1.0, abs(rhs_row), box)
                if margin < -tol:
                    return f"stability constraint violated (margin {margin:.3g})"
            return ""
        # a finite sum proves every entry finite; only otherwise look entry by entry
        if not math.isfinite(float(np.sum(res.w))) and not np.all(np.isfinite(res.w)):
            return "non-finite solution"
        inputs = res.w.reshape(cfg.N, NU + NX)[:, :NU]
        excess = float((np.abs(inputs) - u_max).max())
        if excess > cfg.bound_tol:
            return f"input bound violated by {excess:.3g}"
        if cfg.stability_constraint:
            u0 = np.minimum(np.maximum(inputs[0], -u_max), u_max)
            margin = float(g_row @ u0) - rhs_row
            tol = cfg.margin_tol * max(1.0, abs(rhs_row), float(np.abs(g_row) @ u_max))
            if margin < -tol:
                return f"stability constraint violated (margin {margin:.3g})"
        return ""

    def _warm_start(self, x: np.ndarray, t: float, reference: Reference,
                    wind: np.ndarray | None = None) -> np.ndarray:
        """Shifted previous solution, or the rolled-out auxiliary law on the first step."""
        cfg, spec = self.config, self.spec
        if self._w_prev is not None and self._t_prev is not None:
            shift = int(round((t - self._t_prev) / cfg.delta))
            if 0 <= shift <= cfg.N:
                # blocks [u_k, x_{k+1}]: drop the first ``shift``, repeat the last (into a
                # fresh array: the previous step's record may still hold the old one)
                prev = self._w_prev.reshape(cfg.N, NU + NX)
                body = np.empty_like(prev)
                keep = cfg.N - shift
                body[:keep] = prev[shift:]
                body[keep:] = prev[-1]
                # keep the guessed yaw on the measured branch (psi is column NU + 3)
                turns = round((float(x[3]) - float(body[0, NU + 3])) / (2 * math.pi))
                if turns:
                    body[:, NU + 3] += 2 * math.pi * turns
                return body.reshape(-1)
        pred_x, pred_u = lbsc_rollout(
            x, t, reference, self.model, cfg.gains, cfg.N, cfg.delta, cfg.rk4_substeps, wind
        )
        return spec.join(pred_x[1:], pred_u)

    def _fallback_prediction(
        self, x: np.ndarray, t: float, reference: Reference, u0: np.ndarray,
        wind: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        cfg = self.config
        pred_x, pred_u = lbsc_rollout(
            x, t, reference, self.model, cfg.gains, cfg.N, cfg.delta, cfg.rk4_substeps, wind
        )
        pred_u[0] = u0
        return pred_x, pred_u

    def _nonfinite_record(self, x: np.ndarray, t: float) -> StepRecord:
        self.fallback_count += 1
        self.reset()
        N = self.config.N
        nan = float("nan")
        return StepRecord(
            t=float(t), u=np.zeros(NU), h=np.full(NU, nan), h_saturated=False, status="rejected",
            iterations=0, solve_ms=0.0, cost=nan, V=nan, margin=nan, fallback=True,
            fallback_reason="non-finite state", predicted_states=np.full((N + 1, NX), nan),
            predicted_inputs=np.zeros((N, NU)),
        )
