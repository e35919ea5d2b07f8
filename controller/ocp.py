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

    p = [x (8), x_r,0..N ((N+1) * 8), obstacle slots (M * 6), g (4), g'h (1)]

one obstacle slot = [cx, cy, cz, r_s, lambda, zmask] with zmask 1 for a sphere and 0 for a
vertical cylinder; an unused slot has lambda = 0.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from controller.model import NU, NX, QuadModel, rk4_casadi
from controller.obstacles import Obstacle, obstacle_cost_casadi

#: Numbers per obstacle parameter slot: centre (3), safety radius, lambda, zmask.
OBSTACLE_SLOT = 6
#: How the indefinite Hessian of the sigmoid obstacle term is convexified in the fast path.
HESSIAN_MODES = ("project", "gauss_newton", "mirror")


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

    @property
    def nw(self) -> int:
        return self.N * (NX + NU)

    @property
    def ng(self) -> int:
        return self.N * NX + (1 if self.stability_constraint else 0)

    @property
    def np_(self) -> int:
        return NX + (self.N + 1) * NX + self.max_obstacles * OBSTACLE_SLOT + NU + 1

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
    slots[:, 2] = -1e3  # far away, and lambda 0 anyway
    for i, ob in enumerate(obstacles):
        zmask = 0.0 if ob.shape == "cylinder" else 1.0
        slots[i] = [*ob.center, ob.safety_radius, lam, zmask]
    return slots.ravel()


def shift_yaw_branch(x_ref: np.ndarray, psi_measured: float) -> np.ndarray:
    """Reference rows (n, 8) with the yaw column moved by the multiple of 2 pi that brings its
    first entry nearest ``psi_measured`` (rad); the reference stays continuous along the rows."""
    out = np.array(x_ref, dtype=float, copy=True)
    turns = np.round((psi_measured - out[0, 3]) / (2.0 * np.pi))
    out[:, 3] += 2.0 * np.pi * turns
    return out


class Ocp:
    """Symbolic P(x): ``w``, ``p``, cost ``J``, constraints ``g`` with bounds, and the
    Gauss-Newton QP data for real-time iterations. Built once per spec."""

    def __init__(self, spec: OcpSpec) -> None:
        self.spec = spec
        N, d = spec.N, spec.delta
        S = np.array(spec.S).reshape(NU, NU)
        F = np.array(spec.F).reshape(NU, NU)
        Q = ca.DM(np.diag(spec.Q))
        R = ca.DM(np.diag(spec.R))
        Qf = ca.DM(np.diag(spec.Q_terminal))

        w = ca.SX.sym("w", spec.nw)
        p = ca.SX.sym("p", spec.np_)
        self.w, self.p = w, p
        xs = [w[spec.x_index(k)] for k in range(N + 1)]
        us = [w[spec.u_index(k)] for k in range(N)]
        off = NX
        xr = [p[off + k * NX : off + (k + 1) * NX] for k in range(N + 1)]
        off += (N + 1) * NX
        obs = [p[off + j * OBSTACLE_SLOT : off + (j + 1) * OBSTACLE_SLOT] for j in range(spec.max_obstacles)]
        off += spec.max_obstacles * OBSTACLE_SLOT
        g_stab = p[off : off + NU]
        rhs_stab = p[off + NU]
        self.x_meas = p[0:NX]

        # one-stage integrator as a function, so the graph shares the RK4 structure
        xk, uk = ca.SX.sym("xk", NX), ca.SX.sym("uk", NU)
        f_disc = ca.Function("f_disc", [xk, uk], [rk4_casadi(xk, uk, d, S, F, spec.rk4_substeps)])

        cost = 0
        gaps = []
        h_oa = []  # convexified obstacle Hessian blocks per stage (3x3), for the fast path
        for k in range(N):
            e = xs[k] - xr[k]
            oa = 0
            if spec.obstacle_cost:
                pos = xs[k][0:3]
                for slot in obs:
                    p_eff = ca.vertcat(pos[0], pos[1], slot[5] * pos[2] + (1 - slot[5]) * slot[2])
                    oa += obstacle_cost_casadi(p_eff, slot[0:3], slot[3], slot[4], spec.obstacle_k)
            cost += d * (ca.bilin(Q, e, e) + oa + ca.bilin(R, us[k], us[k]))
            gaps.append(f_disc(xs[k], us[k]) - xs[k + 1])
        eN = xs[N] - xr[N]
        cost += ca.bilin(Qf, eN, eN)
        self.J = cost

        rows = []
        lbg, ubg = [], []
        for k in range(N):
            rows.append(gaps[k])
            lbg += [0.0] * NX
            ubg += [0.0] * NX
            if k == 0 and spec.stability_constraint:
                rows.append(ca.dot(g_stab, us[0]) - rhs_stab)
                lbg.append(0.0)
                ubg.append(np.inf)
        self.g = ca.vertcat(*rows)
        self.lbg = np.array(lbg)
        self.ubg = np.array(ubg)
        self._obs = obs
        self._xs, self._us = xs, us
        self._h_oa = h_oa

    # ------------------------------------------------------------------ numeric helpers
    def pack_params(
        self, x: np.ndarray, x_ref: np.ndarray, obstacle_block: np.ndarray, g: np.ndarray, rhs: float
    ) -> np.ndarray:
        """p from the measured state (8,), reference rows (N+1, 8), the obstacle block,
        the stability-constraint gradient g (4,) and right-hand side g'h."""
        return np.concatenate([x, np.asarray(x_ref).ravel(), obstacle_block, g, [rhs]])

    def variable_bounds(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(lbw, ubw): x_0 fixed to x, |u| <= u_max, other states free."""
        spec = self.spec
        lbw = np.full(spec.nw, -np.inf)
        ubw = np.full(spec.nw, np.inf)
        u_max = np.array(spec.u_max)
        for k in range(spec.N):
            lbw[spec.u_index(k)] = -u_max
            ubw[spec.u_index(k)] = u_max
        lbw[spec.x_index(0)] = x
        ubw[spec.x_index(0)] = x
        return lbw, ubw

    # ------------------------------------------------------------------ CasADi functions
    def cost_function(self) -> ca.Function:
        """J(w, p)."""
        return ca.Function("nmpc_cost", [self.w, self.p], [self.J], ["w", "p"], ["J"])

    def obstacle_hessian(self, mode: str) -> ca.SX:
        """Positive semidefinite approximation of the Hessian of the obstacle terms w.r.t. w
        (block diagonal on the positions). The exact Hessian of lambda*sigmoid(k d) is

            -2 lambda k s' D + 4 lambda k^2 s'' o o',  o = D (p - p_o), s' = s(1-s), s'' = s'(1-2s)

        with eigenvalue -2 lambda k s' (< 0) across and -2 lambda k s' + 4 lambda k^2 s'' |o|^2 along
        ``o``. ``project`` clips the negative eigenvalues to 0, ``mirror`` flips their sign,
        ``gauss_newton`` keeps max(0, 4 lambda k^2 s'') o o' (the convex-outer-function GN term).
        """
        if mode not in HESSIAN_MODES:
            raise ValueError(f"obstacle Hessian mode must be one of {HESSIAN_MODES}, got {mode!r}")
        spec = self.spec
        H = ca.SX(spec.nw, spec.nw)
        if not spec.obstacle_cost:
            return H
        kk = spec.obstacle_k
        for k in range(spec.N):
            pos = self._xs[k][0:3]
            blk = ca.SX(3, 3)
            for slot in self._obs:
                zm = slot[5]
                o = ca.vertcat(pos[0] - slot[0], pos[1] - slot[1], zm * (pos[2] - slot[2]))
                D = ca.diag(ca.vertcat(1, 1, zm))
                rho2 = ca.dot(o, o)
                s = 1.0 / (1.0 + ca.exp(-kk * (slot[3] ** 2 - rho2)))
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
            i0 = spec.x_index(k).start
            H[i0 : i0 + 3, i0 : i0 + 3] = spec.delta * blk
        return H

    def qp_function(self, hessian_mode: str) -> ca.Function:
        """(w, p) -> (H, q, A, lba, uba, lbx, ubx): the Gauss-Newton QP in the step dw at w.

        H = exact Hessian of the quadratic terms + convexified obstacle Hessian, q = grad J,
        A = dg/dw, bounds shifted by g(w) and w. Inputs: x_0 in w should equal the measured
        state (then its bound row is dx_0 = 0)."""
        spec = self.spec
        Hq = ca.SX(spec.nw, spec.nw)
        Qd, Rd, Qfd = (np.array(spec.Q), np.array(spec.R), np.array(spec.Q_terminal))
        for k in range(spec.N):
            i = spec.x_index(k).start
            for a in range(NX):
                Hq[i + a, i + a] = 2 * spec.delta * Qd[a]
            j = spec.u_index(k).start
            for a in range(NU):
                Hq[j + a, j + a] = 2 * spec.delta * Rd[a]
        iN = spec.x_index(spec.N).start
        for a in range(NX):
            Hq[iN + a, iN + a] = 2 * Qfd[a]
        H = Hq + self.obstacle_hessian(hessian_mode)
        q = ca.gradient(self.J, self.w)
        A = ca.jacobian(self.g, self.w)
        gv = self.g
        lba = ca.DM(self.lbg) - gv
        uba = ca.DM(self.ubg) - gv
        lbw_u = np.full(spec.nw, -np.inf)
        ubw_u = np.full(spec.nw, np.inf)
        u_max = np.array(spec.u_max)
        for k in range(spec.N):
            lbw_u[spec.u_index(k)] = -u_max
            ubw_u[spec.u_index(k)] = u_max
        lbx = ca.SX(ca.DM(lbw_u)) - self.w
        ubx = ca.SX(ca.DM(ubw_u)) - self.w
        i0 = spec.x_index(0)
        lbx[i0] = self.x_meas - self.w[i0]
        ubx[i0] = self.x_meas - self.w[i0]
        return ca.Function(
            "nmpc_qp",
            [self.w, self.p],
            [H, q, A, lba, uba, lbx, ubx],
            ["w", "p"],
            ["H", "q", "A", "lba", "uba", "lbx", "ubx"],
        )
