"""The paper's optimal-control problem P(x) as one CasADi SX graph, built once.

Decision variables (the layout structure-exploiting QP solvers expect)::

    w = [u_0, x_1, u_1, ..., x_{N-1}, u_{N-1}, x_N]      (12 N,)

The measured state x_0 is a parameter, not a variable (an equality-bounded variable would
leave an interior-point QP solver no interior).

Constraints, in the order HPIPM expects ([gap_0, lincon_0, gap_1, gap_2, ...])::

    gap_k   = F(x_k, u_k) - x_{k+1} = 0        (8 rows each, RK4 over delta with held u_k)
    lincon_0 = g' u_0 >= g' h(x)               (1 row, only with the stability constraint)

and the bounds ``|u_k,i| <= u_max_i`` (states are free).

Cost (the paper's integral by the rectangle rule on the sampling grid, plus a terminal term)::

    J = delta * sum_{k<N} [ |x_k - x_r,k|_Q^2 + sum_j J_oa,j(p_k) + |u_k|_R^2 ]
        + |x_N - x_r,N|_Qf^2

The terminal term is not multiplied by delta (the acados convention: it stands for the cost
beyond the horizon). Yaw error: the caller passes a reference whose yaw row has been shifted
by a multiple of 2 pi to the branch nearest the measured yaw (see ``shift_yaw_branch``), so the
plain difference ``psi_k - psi_r,k`` is the wrapped error for every state the horizon can
reach in one second, and the cost stays a smooth quadratic (no atan2 kink, no 1 - cos
flattening of large errors).

Parameters (so a step never rebuilds anything)::

    p = [x (8), x_r,0..N ((N+1) * 8), obstacle slots (M * 6), wind (3), g (4), g'h (1),
         neighbour slots (N * M_n * 6)]

one obstacle slot = [cx, cy, cz, r_s, lambda, zmask] with zmask 1 for a sphere and 0 for a
vertical cylinder; an unused slot has lambda = 0.

Moving obstacles ("neighbours", e.g. the other vehicles of a fleet): ``max_neighbours`` = M_n
extra slots *per stage*, stage-major (stage k's M_n slots, then stage k + 1's), in the same
6-number format, so stage k's cost sees the static slots plus stage k's neighbour slots. A
neighbour's slot at stage k holds where it will be at this problem's stage time t + k delta.
With M_n = 0 (the default) the block is empty and P(x) is exactly the problem without it; an
inactive neighbour slot has lambda = 0 and sits far away (``neighbour_slots``).

Prediction model with a known wind ``w`` (ENU m/s, the ``wind`` parameter, zeros = the
paper's model): the velocity loop regulates the air-relative velocity, as in
``controller.simulate``'s plant,

    eta_dot = R(psi) v_b,    v_b_dot = S (v_b - R(psi)' [w, 0]) + F u,

evaluated inside every RK4 stage with that stage's psi. With w = 0 every wind term is an exact
zero, so the numbers equal those of the undisturbed model.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from controller.model import NU, NX, QuadModel
from controller.model_casadi import rotation_casadi
from controller.nmpc_config import HessianMode, values
from controller.obstacles import Obstacle, ObstacleShape

#: Numbers per obstacle parameter slot: centre (3), safety radius, lambda, zmask.
OBSTACLE_SLOT = 6
#: Numbers of the wind parameter block (ENU m/s).
NWIND = 3
#: How the indefinite Hessian of the sigmoid obstacle term is convexified in the fast path.
HESSIAN_MODES = values(HessianMode)


@dataclass(frozen=True)
class OcpSpec:
    """Everything that fixes the structure of P(x) (the codegen cache key is built from it)."""

    N: int
    delta: float
    Q: tuple[float, ...]
    R: tuple[float, ...]
    Q_terminal: tuple[float, ...]
    S: tuple[float, ...]
    F: tuple[float, ...]
    u_max: tuple[float, ...]
    rk4_substeps: int
    max_obstacles: int
    obstacle_k: float
    stability_constraint: bool
    obstacle_cost: bool
    max_neighbours: int = 0

    @property
    def n_slots(self) -> int:
        """Obstacle slots each stage's cost sees: static + neighbour."""
        return self.max_obstacles + self.max_neighbours

    @property
    def nw(self) -> int:
        return self.N * (NX + NU)

    @property
    def ng(self) -> int:
        return self.N * NX + (1 if self.stability_constraint else 0)

    @property
    def np_(self) -> int:
        return (
            NX + (self.N + 1) * NX + self.max_obstacles * OBSTACLE_SLOT + NWIND + NU + 1
            + self.N * self.max_neighbours * OBSTACLE_SLOT
        )

    def x_index(self, k: int) -> slice:
        """Indices of x_k in w (1 <= k <= N)."""
        start = k * (NX + NU) - NX
        return slice(start, start + NX)

    def u_index(self, k: int) -> slice:
        """Indices of u_k in w (0 <= k < N)."""
        start = k * (NX + NU)
        return slice(start, start + NU)

    def split(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(states x_1..x_N (N, 8), inputs u_0..u_{N-1} (N, 4)) from w."""
        body = np.asarray(w, dtype=float).reshape(self.N, NU + NX)
        return body[:, NU:].copy(), body[:, :NU].copy()

    def join(self, states: np.ndarray, inputs: np.ndarray) -> np.ndarray:
        """w from states x_1..x_N (N, 8) and inputs u_0..u_{N-1} (N, 4)."""
        return np.hstack([inputs, states]).ravel()


def make_spec(model: QuadModel, **kw) -> OcpSpec:
    """An OcpSpec from a model and the numeric settings (tuples so the spec hashes stably)."""

    def tup(a) -> tuple[float, ...]:
        return tuple(float(v) for v in np.asarray(a, dtype=float).ravel())

    return OcpSpec(
        S=tup(model.S), F=tup(model.F), u_max=tup(model.u_max),
        **{k: (tup(v) if k in ("Q", "R", "Q_terminal") else v) for k, v in kw.items()},
    )


def obstacle_slots(obstacles: Sequence[Obstacle], max_obstacles: int, lam: float) -> np.ndarray:
    """The obstacle parameter block (max_obstacles * 6,); unused slots get lambda = 0."""
    if len(obstacles) > max_obstacles:
        raise ValueError(
            f"{len(obstacles)} obstacles given but the problem has max_obstacles={max_obstacles} "
            "slots (raise NmpcConfig.max_obstacles)"
        )
    slots = np.zeros((max_obstacles, OBSTACLE_SLOT))
    slots[:, 3] = 1.0  # harmless radius for empty slots
    slots[:, 2] = -100.0  # far below, and lambda 0 anyway
    for i, ob in enumerate(obstacles):
        zmask = 0.0 if ob.shape == ObstacleShape.CYLINDER else 1.0
        slots[i] = [*ob.center, ob.safety_radius, lam, zmask]
    return slots.ravel()


#: Where an inactive neighbour slot sits (ENU m): far below, with lambda = 0 as well.
INACTIVE_NEIGHBOUR_Z = -1000.0


def neighbour_slots(
    positions: np.ndarray | None, max_neighbours: int, N: int, radius: float, lam: float,
    shape: ObstacleShape | str = ObstacleShape.SPHERE,
) -> np.ndarray:
    """The neighbour parameter block (N * max_neighbours * 6,), stage-major.

    ``positions`` (n, N, 3) ENU m: neighbour j's centre at stage k (this problem's time
    t + k delta), or None for none; a non-finite row (position unknown at that stage) leaves
    that slot inactive. Every active slot is a ``shape`` ("sphere", or "cylinder": vertical,
    horizontal distance only) of safety radius ``radius`` (m) with weight ``lam``; inactive
    slots are spheres with lambda 0 at z = ``INACTIVE_NEIGHBOUR_Z``."""
    if shape not in values(ObstacleShape):
        raise ValueError(f"neighbour shape must be 'sphere' or 'cylinder', got {shape!r}")
    slots = np.zeros((N, max_neighbours, OBSTACLE_SLOT))
    slots[:, :, 2] = INACTIVE_NEIGHBOUR_Z
    slots[:, :, 3] = 1.0
    slots[:, :, 5] = 1.0
    if positions is not None and max_neighbours > 0:
        pos = np.asarray(positions, dtype=float)
        if pos.ndim != 3 or pos.shape[1] != N or pos.shape[2] != 3:
            raise ValueError(f"neighbour positions must have shape (n, N={N}, 3), got {pos.shape}")
        if pos.shape[0] > max_neighbours:
            raise ValueError(
                f"{pos.shape[0]} neighbours given but the problem has max_neighbours="
                f"{max_neighbours} slots (raise NmpcConfig.max_neighbours)"
            )
        for j in range(pos.shape[0]):
            ok = np.all(np.isfinite(pos[j]), axis=1)
            slots[ok, j, 0:3] = pos[j][ok]
            slots[ok, j, 3] = radius
            slots[ok, j, 4] = lam
            slots[ok, j, 5] = 0.0 if shape == ObstacleShape.CYLINDER else 1.0
    return slots.ravel()


def shift_yaw_branch(x_ref: np.ndarray, psi_measured: float) -> np.ndarray:
    """Reference rows (n, 8) with the yaw column moved by the multiple of 2 pi that brings its
    first entry nearest ``psi_measured`` (rad); the reference stays continuous along the rows."""
    out = np.array(x_ref, dtype=float, copy=True)
    turns = np.round((psi_measured - out[0, 3]) / (2.0 * np.pi))
    out[:, 3] += 2.0 * np.pi * turns
    return out


#: Clamp of the sigmoid's exponent: exp(60) ~ 1e26 keeps lambda / (1 + e) and its derivatives
#: finite (the unclamped exp(-k d) overflows to inf beyond ~12 m at k = 5, and autodiff then
#: gives inf/inf = NaN gradients); the clamped potential differs by < 1e-26 lambda.
EXP_CLAMP = 60.0


def sigmoid_potential(pos, slot, k: float):
    """The paper's J_oa = lambda / (1 + exp(-k d)), d = r_s^2 - |D (p - p_o)|^2, for one
    parameter slot [cx, cy, cz, r_s, lambda, zmask] (D = diag(1, 1, zmask)). Same formula as
    ``controller.obstacles.obstacle_cost`` (numpy) with the exponent clamped (``EXP_CLAMP``)."""
    off = ca.vertcat(pos[0] - slot[0], pos[1] - slot[1], slot[5] * (pos[2] - slot[2]))
    d = slot[3] ** 2 - ca.dot(off, off)
    return slot[4] / (1.0 + ca.exp(ca.fmin(-k * d, EXP_CLAMP)))


def dynamics_wind_casadi(x, u, wind, S: np.ndarray, F: np.ndarray):
    """x_dot under a known wind (3,) ENU m/s: eta_dot = R v_b, v_b_dot = S (v_b - R' [w, 0]) + F u
    (CasADi; S, F numeric 4x4). The same disturbance as ``controller.simulate``'s plant."""
    v_b = x[4:8]
    R = rotation_casadi(x[3])
    w4 = ca.vertcat(wind[0], wind[1], wind[2], 0)
    eta_dot = R @ v_b
    v_dot = ca.DM(S) @ (v_b - R.T @ w4) + ca.DM(F) @ u
    return ca.vertcat(eta_dot, v_dot)


def rk4_wind_casadi(x, u, wind, dt: float, S: np.ndarray, F: np.ndarray, substeps: int = 1):
    """RK4 of ``dynamics_wind_casadi`` over dt (s) with held u and wind; the wind term is
    re-evaluated at every RK4 stage with that stage's psi."""
    h = dt / substeps
    for _ in range(substeps):
        k1 = dynamics_wind_casadi(x, u, wind, S, F)
        k2 = dynamics_wind_casadi(x + 0.5 * h * k1, u, wind, S, F)
        k3 = dynamics_wind_casadi(x + 0.5 * h * k2, u, wind, S, F)
        k4 = dynamics_wind_casadi(x + h * k3, u, wind, S, F)
        x = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


class Ocp:
    """Symbolic P(x): ``w``, ``p``, cost ``J``, constraints ``g`` with bounds (the exact NLP, an
    SX graph, for IPOPT) and the Gauss-Newton QP data for real-time iterations (an MX graph
    that maps one SX stage function over the horizon, so generated C code and its compile
    time do not grow with N). Both are built from the same stage functions."""

    def __init__(self, spec: OcpSpec) -> None:
        self.spec = spec
        N = spec.N
        self._build_stage_functions()
        w = ca.SX.sym("w", spec.nw)
        p = ca.SX.sym("p", spec.np_)
        self.w, self.p = w, p
        x_meas, xr, obs, wind, g_stab, rhs_stab = self.split_params(p)
        obs_all = self.stage_obstacles(obs, p)
        obs_k = [obs_all if spec.max_neighbours == 0 else obs_all[:, k] for k in range(N)]
        xs = [x_meas] + [w[spec.x_index(k)] for k in range(1, N + 1)]
        us = [w[spec.u_index(k)] for k in range(N)]
        cost = 0
        rows, lbg, ubg = [], [], []
        for k in range(N):
            cost += self.stage_cost(xs[k], us[k], xr[:, k], obs_k[k])
            rows.append(self.f_disc(xs[k], us[k], wind) - xs[k + 1])
            lbg += [0.0] * NX
            ubg += [0.0] * NX
            if k == 0 and spec.stability_constraint:
                rows.append(ca.dot(g_stab, us[0]) - rhs_stab)
                lbg.append(0.0)
                ubg.append(np.inf)
        cost += self.terminal_cost(xs[N], xr[:, N])
        self.J = cost
        self.g = ca.vertcat(*rows)
        self.lbg = np.array(lbg)
        self.ubg = np.array(ubg)

    # ------------------------------------------------------------------ building blocks
    def split_params(self, p):
        """(x (8,), x_r (8, N+1), obstacle block (6 M,), wind (3,), g (4,), g'h) views of p."""
        spec = self.spec
        N = spec.N
        off = NX
        xr = ca.reshape(p[off : off + (N + 1) * NX], NX, N + 1)
        off += (N + 1) * NX
        obs = p[off : off + spec.max_obstacles * OBSTACLE_SLOT]
        off += spec.max_obstacles * OBSTACLE_SLOT
        wind = p[off : off + NWIND]
        off += NWIND
        return p[0:NX], xr, obs, wind, p[off : off + NU], p[off + NU]

    def stage_obstacles(self, obs, p):
        """The obstacle argument of the stage functions: ``obs`` itself (one column, the same
        for every stage) without neighbour slots, else a (n_slots * 6, N) matrix whose column k
        is [static slots; stage k's neighbour slots]."""
        spec = self.spec
        if spec.max_neighbours == 0:
            return obs
        n = spec.max_neighbours * OBSTACLE_SLOT
        off = self.param_offsets()["neighbours"]
        nbr = ca.reshape(p[off : off + spec.N * n], n, spec.N)
        return ca.vertcat(ca.repmat(obs, 1, spec.N), nbr)

    def _build_stage_functions(self) -> None:
        spec = self.spec
        d = spec.delta
        S = np.array(spec.S).reshape(NU, NU)
        F = np.array(spec.F).reshape(NU, NU)
        Q, R, Qf = (ca.DM(np.diag(v)) for v in (spec.Q, spec.R, spec.Q_terminal))
        x, u = ca.SX.sym("x", NX), ca.SX.sym("u", NU)
        wind = ca.SX.sym("wind", NWIND)
        xr = ca.SX.sym("xr", NX)
        obs = ca.SX.sym("obs", spec.n_slots * OBSTACLE_SLOT)
        m = OBSTACLE_SLOT
        slots = [obs[j * m : (j + 1) * m] for j in range(spec.n_slots)]
        self.f_disc = ca.Function(
            "f_disc", [x, u, wind], [rk4_wind_casadi(x, u, wind, d, S, F, spec.rk4_substeps)]
        )
        oa = 0
        if spec.obstacle_cost:
            for slot in slots:
                oa += sigmoid_potential(x[0:3], slot, spec.obstacle_k)
        e = x - xr
        l_stage = d * (ca.bilin(Q, e, e) + oa + ca.bilin(R, u, u))
        self.stage_cost = ca.Function("stage_cost", [x, u, xr, obs], [l_stage])
        eN = x - xr
        self.terminal_cost = ca.Function("terminal_cost", [x, xr], [ca.bilin(Qf, eN, eN)])
        self._sym = (x, u, xr, obs, slots, l_stage, e)
        self._wind_sym = wind

    def obstacle_hessian_block(self, mode: str) -> ca.Function:
        """(x, obs) -> 3x3 PSD approximation of the Hessian of the obstacle terms w.r.t. the
        position, times delta. The exact Hessian of lambda*sigmoid(k d) is

            -2 lambda k s' D + 4 lambda k^2 s'' o o',  o = D (p - p_o), s' = s(1-s), s'' = s'(1-2s)

        with eigenvalue -2 lambda k s' (< 0) across ``o`` and
        -2 lambda k s' + 4 lambda k^2 s'' |o|^2 along it. ``project`` clips the negative
        eigenvalues to 0, ``mirror`` flips their sign, ``gauss_newton`` keeps
        max(0, 4 lambda k^2 s'') o o' (the convex-outer-function GN term).
        """
        if mode not in HESSIAN_MODES:
            raise ValueError(f"obstacle Hessian mode must be one of {HESSIAN_MODES}, got {mode!r}")
        spec = self.spec
        x, _, _, obs, slots, _, _ = self._sym
        kk = spec.obstacle_k
        blk = ca.SX(3, 3)
        if spec.obstacle_cost:
            pos = x[0:3]
            for slot in slots:
                zm = slot[5]
                o = ca.vertcat(pos[0] - slot[0], pos[1] - slot[1], zm * (pos[2] - slot[2]))
                D = ca.diag(ca.vertcat(1, 1, zm))
                rho2 = ca.dot(o, o)
                s = 1.0 / (1.0 + ca.exp(ca.fmin(-kk * (slot[3] ** 2 - rho2), EXP_CLAMP)))
                s1 = s * (1 - s)
                s2 = s1 * (1 - 2 * s)
                lam = slot[4]
                across = -2 * lam * kk * s1
                along_over_rho2 = across / (rho2 + 1e-9) + 4 * lam * kk**2 * s2
                oo = o @ o.T
                if mode == "project":
                    blk += ca.fmax(along_over_rho2, 0) * oo
                elif mode == "gauss_newton":
                    blk += ca.fmax(4 * lam * kk**2 * s2, 0) * oo
                else:  # mirror
                    blk += ca.fabs(along_over_rho2) * oo - across * (D - oo / (rho2 + 1e-9))
        return ca.Function("oa_hess", [x, obs], [spec.delta * blk])

    def _stage_qp_function(self, mode: str) -> ca.Function:
        """(x_k, u_k, x_{k+1}, x_r,k, obs, wind) -> (A_k, B_k, gap_k, Hxx_k, q_x, q_u, l_k)."""
        spec = self.spec
        x, u, xr, obs, _, l_stage, _ = self._sym
        wind = self._wind_sym
        x_next = ca.SX.sym("x_next", NX)
        xn = self.f_disc(x, u, wind)
        A = ca.jacobian(xn, x)
        B = ca.jacobian(xn, u)
        Hxx = ca.SX(NX, NX)
        for a in range(NX):
            Hxx[a, a] = 2 * spec.delta * spec.Q[a]
        Hxx[0:3, 0:3] += self.obstacle_hessian_block(mode)(x, obs)
        qx = ca.gradient(l_stage, x)
        qu = ca.gradient(l_stage, u)
        return ca.Function(
            "stage_qp", [x, u, x_next, xr, obs, wind],
            [ca.densify(A), ca.densify(B), xn - x_next, Hxx, qx, qu, l_stage],
        )

    def stage_arrays_function(self, hessian_mode: str) -> ca.Function:
        """(w, p) -> dense per-stage QP blocks for a direct HPIPM driver, column-major,
        stage k at offset k * block size (stage 0's A, Q, q are unused: x_0 is a parameter):

            A (8 x 8N), B (8 x 4N), b (8 x N) = F(x_k, u_k) - x_{k+1},
            Q (8 x 8N) Gauss-Newton state Hessian, q (8 x N), r (4 x N) gradients,
            QN (8 x 8), qN (8) terminal Hessian and gradient, J the cost at w.

        HPIPM's stage model is dx_{k+1} = A_k dx_k + B_k du_k + b_k with the cost
        1/2 [du; dx]' [R 0; 0 Q] [du; dx] + r' du + q' dx, R = 2 delta diag(R)."""
        spec = self.spec
        N = spec.N
        stage = self._stage_qp_function(hessian_mode).map(N, "serial")
        w = ca.MX.sym("w", spec.nw)
        p = ca.MX.sym("p", spec.np_)
        x_meas, xr, obs, wind, _, _ = self.split_params(p)
        obs = self.stage_obstacles(obs, p)
        body = ca.reshape(w, NU + NX, N)
        U, Xn = body[0:NU, :], body[NU:, :]
        X = ca.horzcat(x_meas, Xn[:, 0 : N - 1])
        A_all, B_all, gap, Hxx_all, qx, qu, l_all = stage(X, U, Xn, xr[:, 0:N], obs, wind)
        Qf = ca.DM(np.array(spec.Q_terminal))
        eN = Xn[:, N - 1] - xr[:, N]
        QN = ca.DM(np.diag(2 * np.array(spec.Q_terminal)))
        J = ca.sum2(l_all) + ca.dot(Qf * eN, eN)
        return ca.Function(
            "nmpc_rti_data", [w, p],
            [A_all, B_all, gap, ca.densify(Hxx_all), qx, qu, ca.densify(ca.MX(QN)),
             2 * Qf * eN, J],
            ["w", "p"], ["A", "B", "b", "Q", "q", "r", "QN", "qN", "J"],
        )

    def param_offsets(self) -> dict[str, int]:
        """Offsets of the blocks inside p."""
        spec = self.spec
        off_obs = NX + (spec.N + 1) * NX
        off_wind = off_obs + spec.max_obstacles * OBSTACLE_SLOT
        off_g = off_wind + NWIND
        return {"x": 0, "x_ref": NX, "obstacles": off_obs, "wind": off_wind, "g": off_g,
                "rhs": off_g + NU, "neighbours": off_g + NU + 1}

    # ------------------------------------------------------------------ numeric helpers
    def pack_params(
        self, x: np.ndarray, x_ref: np.ndarray, obstacle_block: np.ndarray, g: np.ndarray,
        rhs: float, wind: np.ndarray | None = None,
        neighbour_block: np.ndarray | None = None,
    ) -> np.ndarray:
        """p from the measured state (8,), reference rows (N+1, 8), the obstacle block,
        the stability-constraint gradient g (4,), right-hand side g'h, the wind (3,) ENU m/s
        (None: zeros) and the neighbour block (``neighbour_slots``; None: all inactive)."""
        spec = self.spec
        w = np.zeros(NWIND) if wind is None else np.asarray(wind, dtype=float).reshape(NWIND)
        if neighbour_block is None:
            neighbour_block = neighbour_slots(None, spec.max_neighbours, spec.N, 1.0, 0.0)
        return np.concatenate(
            [x, np.asarray(x_ref).ravel(), obstacle_block, w, g, [rhs], neighbour_block]
        )

    def variable_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(lbw, ubw): |u| <= u_max, states free."""
        spec = self.spec
        lbw = np.full(spec.nw, -np.inf)
        ubw = np.full(spec.nw, np.inf)
        u_max = np.array(spec.u_max)
        for k in range(spec.N):
            lbw[spec.u_index(k)] = -u_max
            ubw[spec.u_index(k)] = u_max
        return lbw, ubw

    # ------------------------------------------------------------------ CasADi functions
    def cost_function(self) -> ca.Function:
        """J(w, p) (SX graph of the whole horizon)."""
        return ca.Function("nmpc_cost", [self.w, self.p], [self.J], ["w", "p"], ["J"])

    def mapped_cost_function(self) -> ca.Function:
        """J(w, p) as an MX graph mapping the stage cost (small generated code for any N)."""
        spec = self.spec
        N = spec.N
        w = ca.MX.sym("w", spec.nw)
        p = ca.MX.sym("p", spec.np_)
        x_meas, xr, obs, _, _, _ = self.split_params(p)
        obs = self.stage_obstacles(obs, p)
        body = ca.reshape(w, NU + NX, N)
        U, Xn = body[0:NU, :], body[NU:, :]
        X = ca.horzcat(x_meas, Xn[:, 0 : N - 1])
        l_all = self.stage_cost.map(N, "serial")(X, U, xr[:, 0:N], obs)
        J = ca.sum2(l_all) + self.terminal_cost(Xn[:, N - 1], xr[:, N])
        return ca.Function("nmpc_cost_mapped", [w, p], [J], ["w", "p"], ["J"])

    def qp_function(self, hessian_mode: str) -> ca.Function:
        """(w, p) -> (H, q, A, lba, uba, lbx, ubx, J): the Gauss-Newton QP in the step dw at w
        and the cost J(w).

        H = exact Hessian of the quadratic terms + convexified obstacle Hessian (block diagonal),
        q = grad J, A = dg/dw (HPIPM block layout), bounds shifted by g(w) and w."""
        spec = self.spec
        N = spec.N
        stage = self._stage_qp_function(hessian_mode).map(N, "serial")
        w = ca.MX.sym("w", spec.nw)
        p = ca.MX.sym("p", spec.np_)
        x_meas, xr, obs, wind, g_stab, rhs_stab = self.split_params(p)
        obs = self.stage_obstacles(obs, p)
        body = ca.reshape(w, NU + NX, N)  # column k = [u_k; x_{k+1}]
        U = body[0:NU, :]
        Xn = body[NU:, :]
        X = ca.horzcat(x_meas, Xn[:, 0 : N - 1])
        A_all, B_all, gap, Hxx_all, qx, qu, l_all = stage(X, U, Xn, xr[:, 0:N], obs, wind)
        A_k = ca.horzsplit(A_all, NX)
        B_k = ca.horzsplit(B_all, NU)
        Hxx = ca.horzsplit(Hxx_all, NX)
        xN = Xn[:, N - 1]
        eN = xN - xr[:, N]
        Qf = np.array(spec.Q_terminal)
        Hu = ca.MX(ca.DM(np.diag(2 * spec.delta * np.array(spec.R))))
        HN = ca.MX(ca.DM(np.diag(2 * Qf)))
        blocks = [Hu]
        for k in range(1, N):
            blocks += [Hxx[k], Hu]
        blocks.append(HN)
        H = ca.diagcat(*blocks)
        q_parts = [qu[:, 0]]
        for k in range(1, N):
            q_parts += [qx[:, k], qu[:, k]]
        q_parts.append(2 * ca.DM(Qf) * eN)
        q = ca.vertcat(*q_parts)

        # constraint Jacobian, block rows [gap_0; stab; gap_1; ...; gap_{N-1}]
        col_sizes = [NU] + [NX, NU] * (N - 1) + [NX]
        minus_eye = ca.MX(-ca.DM.eye(NX))

        def zero_row(n_rows: int) -> list:
            return [ca.MX(n_rows, c) for c in col_sizes]

        rows = []
        lba, uba = [], []
        row = zero_row(NX)
        row[0], row[1] = B_k[0], minus_eye
        rows.append(ca.horzcat(*row))
        lba.append(-gap[:, 0])
        uba.append(-gap[:, 0])
        if spec.stability_constraint:
            row = zero_row(1)
            row[0] = g_stab.T
            rows.append(ca.horzcat(*row))
            lba.append(rhs_stab - ca.dot(g_stab, U[:, 0]))
            uba.append(ca.MX(ca.DM(np.inf)))
        for k in range(1, N):
            row = zero_row(NX)
            j = 2 * k - 1  # column block of x_k
            row[j], row[j + 1], row[j + 2] = A_k[k], B_k[k], minus_eye
            rows.append(ca.horzcat(*row))
            lba.append(-gap[:, k])
            uba.append(-gap[:, k])
        A = ca.vertcat(*rows)
        lbw, ubw = self.variable_bounds()
        J = ca.sum2(l_all) + ca.bilin(ca.DM(np.diag(Qf)), eN, eN)
        return ca.Function(
            "nmpc_qp", [w, p],
            [H, q, A, ca.vertcat(*lba), ca.vertcat(*uba), ca.DM(lbw) - w, ca.DM(ubw) - w, J],
            ["w", "p"], ["H", "q", "A", "lba", "uba", "lbx", "ubx", "J"],
        )
