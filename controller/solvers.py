"""Solver back-ends for P(x): swappable without touching the formulation in ``controller.ocp``.

* ``IpoptBackend``: CasADi ``nlpsol('ipopt')`` on the exact problem, IPOPT's default options
  (print level off), warm-started with the caller's primal guess.
* ``RtiBackend`` (the ``fast`` path): real-time iteration (one SQP iteration per step by
  default, full step, no globalisation). The QP data (Gauss-Newton Hessian with a PSD treatment
  of the sigmoid obstacle term, gradient, dynamics Jacobians, shifted bounds) come from one
  CasADi SX function that is generated to C and compiled once (``controller.codegen_cache``);
  the QP is solved by HPIPM (Riccati-based interior point, linear in N) through
  ``casadi.conic('hpipm')`` with the OCP structure given (nx = [0, 8, ..., 8], nu = [4, ..., 4, 0],
  ng = [1, 0, ..., 0]).

Both return a ``SolveResult``; the controller decides what to do with failures.
"""

from __future__ import annotations

import hashlib
import logging
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from controller import codegen_cache
from controller.model import NU, NX
from controller.ocp import Ocp

log = logging.getLogger("controller.nmpc")

#: Version tag of the generated code: bump when the generated functions change meaning.
CODEGEN_VERSION = 2


@dataclass
class SolveResult:
    """What a back-end returns: the new primal vector w, a status string, success flag,
    iteration count, the wall time of the solve (s) and the cost J at w."""

    w: np.ndarray
    status: str
    success: bool
    iterations: int
    solve_s: float
    cost: float


class IpoptBackend:
    """IPOPT on the exact NLP (exact Hessian, default options, print level off)."""

    name = "ipopt"

    def __init__(self, ocp: Ocp, max_cpu_time: float | None = None) -> None:
        self.ocp = ocp
        opts: dict = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes"}
        if max_cpu_time is not None:
            opts["ipopt.max_cpu_time"] = float(max_cpu_time)
        nlp = {"x": ocp.w, "p": ocp.p, "f": ocp.J, "g": ocp.g}
        self.solver = ca.nlpsol("nmpc_ipopt", "ipopt", nlp, opts)
        self.lbw, self.ubw = ocp.variable_bounds()
        self._cost_fn = ocp.cost_function()

    def solve(self, w0: np.ndarray, p: np.ndarray) -> SolveResult:
        t0 = time.perf_counter()
        try:
            sol = self.solver(
                x0=w0, p=p, lbx=self.lbw, ubx=self.ubw, lbg=self.ocp.lbg, ubg=self.ocp.ubg
            )
        except RuntimeError as exc:  # CasADi raises on evaluation errors (NaN in the problem)
            return SolveResult(np.full_like(w0, np.nan), f"error: {exc}", False, 0,
                               time.perf_counter() - t0, float("nan"))
        dt = time.perf_counter() - t0
        stats = self.solver.stats()
        return SolveResult(
            w=np.asarray(sol["x"]).ravel(),
            status=str(stats.get("return_status", "?")),
            success=bool(stats.get("success", False)),
            iterations=int(stats.get("iter_count", 0)),
            solve_s=dt,
            cost=float(sol["f"]),
        )

    def cost(self, w: np.ndarray, p: np.ndarray) -> float:
        """J(w, p)."""
        return float(self._cost_fn(w, p))


@dataclass(frozen=True)
class RtiOptions:
    """Options of the fast path: SQP iterations per step, obstacle-Hessian treatment,
    HPIPM mode / iteration limit, the bound used for 'no bound' inside HPIPM, and whether to
    compile the QP-data function to C."""

    sqp_iterations: int = 1
    hessian_mode: str = "project"
    hpipm_mode: str = "speed"
    hpipm_iter_max: int = 50
    hpipm_inf: float = 1e3
    compile: bool = True


class RtiBackend:
    """Real-time iteration with a Gauss-Newton QP solved by HPIPM."""

    name = "fast"

    def __init__(self, ocp: Ocp, options: RtiOptions | None = None) -> None:
        self.ocp = ocp
        self.options = options or RtiOptions()
        spec = ocp.spec
        qp_fn = ocp.qp_function(self.options.hessian_mode)
        cost_fn = ocp.mapped_cost_function()
        self.compiled = False
        self.cache_key = ""
        fns = [qp_fn, cost_fn]
        if self.options.compile:
            # the serialized expression graphs pin down every formula and constant, so any
            # change to the formulation changes the key (the spec is there for readability)
            graph_hash = hashlib.sha256(
                (qp_fn.serialize() + cost_fn.serialize()).encode()
            ).hexdigest()
            self.cache_key = codegen_cache.structure_key(
                "rti-qp", CODEGEN_VERSION, spec, self.options.hessian_mode, ca.__version__,
                codegen_cache.CFLAGS, graph_hash,
            )
            built = codegen_cache.compiled(fns, self.cache_key, "nmpc_rti")
            if built is not None:
                fns, self.compiled = built, True
        self.qp_data, self.cost_fn = fns
        H, _, A, *_ = qp_fn(np.zeros(spec.nw), np.zeros(spec.np_))
        ng = [1 if spec.stability_constraint else 0] + [0] * spec.N
        qp_opts = {
            "N": spec.N,
            "nx": [0] + [NX] * spec.N,
            "nu": [NU] * spec.N + [0],
            "ng": ng,
            "inf": self.options.hpipm_inf,
            "print_time": False,
            "error_on_fail": False,
            "hpipm": {"mode": self.options.hpipm_mode, "iter_max": self.options.hpipm_iter_max},
        }
        self.qp = ca.conic("nmpc_hpipm", "hpipm", {"h": H.sparsity(), "a": A.sparsity()}, qp_opts)
        self._bind_buffers(H.nnz(), A.nnz(), spec.nw, spec.np_, ocp.lbg.size)

    def _bind_buffers(self, nnz_h: int, nnz_a: int, nw: int, np_: int, na: int) -> None:
        """Zero-copy evaluation (casadi FunctionBuffer): the QP-data function writes straight
        into the arrays HPIPM reads, so a step converts no numpy array to a DM (each such
        conversion costs ~25 us, more than the QP data themselves)."""
        self._w = np.zeros(nw)
        self._p = np.zeros(np_)
        self._qp_arrays = {
            "H": np.zeros(nnz_h), "q": np.zeros(nw), "A": np.zeros(nnz_a), "lba": np.zeros(na),
            "uba": np.zeros(na), "lbx": np.zeros(nw), "ubx": np.zeros(nw), "J": np.zeros(1),
        }
        self._dw = np.zeros(nw)
        self._cost = np.zeros(1)
        self._qp_buf, self._qp_eval = self.qp_data.buffer()
        self._qp_buf.set_arg(0, memoryview(self._w))
        self._qp_buf.set_arg(1, memoryview(self._p))
        for i, name in enumerate(["H", "q", "A", "lba", "uba", "lbx", "ubx", "J"]):
            self._qp_buf.set_res(i, memoryview(self._qp_arrays[name]))
        self._conic_buf, self._conic_eval = self.qp.buffer()
        for conic_name, name in [("h", "H"), ("g", "q"), ("a", "A"), ("lba", "lba"),
                                 ("uba", "uba"), ("lbx", "lbx"), ("ubx", "ubx")]:
            self._conic_buf.set_arg(self.qp.index_in(conic_name), memoryview(self._qp_arrays[name]))
        self._conic_buf.set_res(self.qp.index_out("x"), memoryview(self._dw))
        self._cost_buf, self._cost_eval = self.cost_fn.buffer()
        self._cost_buf.set_arg(0, memoryview(self._w))
        self._cost_buf.set_arg(1, memoryview(self._p))
        self._cost_buf.set_res(0, memoryview(self._cost))

    def cost(self, w: np.ndarray, p: np.ndarray) -> float:
        """J(w, p)."""
        return float(self.cost_fn(w, p))

    def solve(self, w0: np.ndarray, p: np.ndarray) -> SolveResult:
        t0 = time.perf_counter()
        self._w[:] = w0
        self._p[:] = p
        iters = 0
        status = "rti"
        success = True
        for _ in range(self.options.sqp_iterations):
            self._qp_eval()
            self._conic_eval()
            st = self._conic_buf.stats()
            iters += int(st.get("iter_count", 0))
            if self._qp_buf.ret() != 0 or self._conic_buf.ret() != 0 or not st.get("success"):
                success = False
                status = f"hpipm status {st.get('return_status')}"
                break
            self._w += self._dw
        if success:
            self._cost_eval()
            cost = float(self._cost[0])
        else:
            cost = float("nan")
        return SolveResult(w=self._w.copy(), status=status, success=success, iterations=iters,
                           solve_s=time.perf_counter() - t0, cost=cost)
