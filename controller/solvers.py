"""Solver back-ends for P(x): swappable without touching the formulation in ``controller.ocp``.

* ``IpoptBackend``: CasADi ``nlpsol('ipopt')`` on the exact NLP (SX graph, exact Hessian),
  IPOPT's default options (print level off; ``max_cpu_time`` = the deadline if one is set),
  warm-started with the caller's primal guess (the shifted previous solution).
* ``RtiBackend`` (the ``fast`` path): real-time iteration - one Gauss-Newton SQP iteration
  per step by default, full step, no globalisation (the acados SQP-RTI scheme). The QP has
  the exact Hessian of the quadratic terms, a PSD approximation of the sigmoid obstacle term
  (``Ocp.obstacle_hessian_block``; its exact Hessian is indefinite) and no multiplier terms
  of the dynamics (Gauss-Newton). Two implementations of the same iteration:

  - native (default): ``controller.rti_native`` - the QP blocks come from CasADi-generated C
    (one stage function mapped over the horizon, so code size and compile time do not grow
    with N) and HPIPM's OCP interior point solver is called directly from C with persistent
    workspace, no state bounds and a one-sided stage-0 constraint; one ctypes call per step;
  - conic (fallback when the native driver cannot be built): the same QP through
    ``casadi.conic('hpipm')`` with the OCP structure given (nx = [0, 8, ..., 8],
    nu = [4, ..., 4, 0], ng = [1, 0, ..., 0]); that interface bounds every state at +-``inf``
    (1e3 here) and re-allocates HPIPM's memory on every call, so it is ~2x slower.

  Why this design (measured on the benchmark scenario, N = 20, 2-core VM): RTI matches
  IPOPT's closed-loop cost (within ~0.2 %) at a fraction of its time; of a native solve
  (~0.15 ms with ``hpipm_mu0 = 1e-2``, 4.1 interior-point iterations) the HPIPM iterations are
  ~85 %, the generated QP data ~6 %; the casadi.conic path took ~0.55 ms and passing numpy
  arrays into CasADi functions costs ~25 us per array, which is why the native driver keeps
  everything in C. Measurements and rejected alternatives: docs/design.md.

Both return a ``SolveResult``; the controller decides what to do with failures.
"""

from __future__ import annotations

import hashlib
import logging
import time
from dataclasses import asdict, dataclass
from typing import Any

import casadi as ca
import numpy as np

from controller import codegen_cache
from controller.model import NU, NX
from controller.nmpc_config import HessianMode, HpipmMode, QpSolver, values
from controller.ocp import Ocp
from controller.rti_native import NativeRti, hpipm_available
from controller.rti_riccati import NativeRiccati

log = logging.getLogger("controller.nmpc")

#: Version tag of the generated code: bump when the generated functions change meaning.
CODEGEN_VERSION = 2
#: QP solvers of the native fast path.
QP_SOLVERS = values(QpSolver)


@dataclass
class SolveResult:
    """What a back-end returns: the new primal vector w, a status string, success flag,
    iteration count, the wall time of the solve (s) and the cost J at w. ``timers``: the
    native driver's C timers (s) [QP data, QP load, QP solve, cost], read as ``profile``."""

    w: np.ndarray
    status: str
    success: bool
    iterations: int
    solve_s: float
    cost: float
    timers: tuple[float, float, float, float] | None = None

    @property
    def profile(self) -> dict[str, float] | None:
        """Where the native solve's time went (ms), built on demand (off the hot path)."""
        if self.timers is None:
            return None
        keys = ("qp_data_ms", "qp_load_ms", "qp_solve_ms", "cost_ms")
        return {k: v * 1e3 for k, v in zip(keys, self.timers, strict=True)}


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
    compile the QP-data function to C. Native driver only: ``hpipm_cond_stages`` (partial
    condensing into this many stages, 0 = off), ``hpipm_ric_alg`` (Riccati variant, -1 = the
    mode's), ``hpipm_mu0`` (initial barrier parameter, 0 = the mode's). ``qp_solver``:
    ``"hpipm"`` (HPIPM from the CasADi wheel) or ``"riccati"`` (``controller.rti_riccati``'s
    size-specialised interior point solver with the same iteration limit, tolerances, mu0 and
    status codes; ``hpipm_mode``, ``hpipm_cond_stages`` and ``hpipm_ric_alg`` do not apply to
    it; if it cannot be built, HPIPM is used)."""

    sqp_iterations: int = 1
    hessian_mode: HessianMode = HessianMode.PROJECT
    hpipm_mode: HpipmMode = HpipmMode.SPEED
    hpipm_iter_max: int = 50
    hpipm_inf: float = 1e3
    hpipm_tol: tuple[float, float, float, float] = (1e-6, 1e-8, 1e-8, 1e-6)
    hpipm_cond_stages: int = 0
    hpipm_ric_alg: int = -1
    hpipm_mu0: float = 1e-2
    compile: bool = True
    native: bool = True
    qp_solver: QpSolver = QpSolver.RICCATI


class RtiBackend:
    """Real-time iteration with a Gauss-Newton QP solved by HPIPM."""

    name = "fast"

    def __init__(self, ocp: Ocp, options: RtiOptions | None = None) -> None:
        self.ocp = ocp
        self.options = options or RtiOptions()
        if self.options.qp_solver not in QP_SOLVERS:
            raise ValueError(
                f"qp_solver must be one of {QP_SOLVERS}, got {self.options.qp_solver!r}"
            )
        self.native: NativeRti | NativeRiccati | None = None
        o = self.options
        # the plain strings: the compiled code's cache keys are made from their repr
        hessian, hpipm_mode = str(o.hessian_mode), str(o.hpipm_mode)
        if o.compile and o.native and o.qp_solver == QpSolver.RICCATI:
            try:
                self.native = NativeRiccati(
                    ocp, hessian, o.hpipm_iter_max, o.hpipm_tol, o.hpipm_mu0
                )
            except (RuntimeError, OSError) as exc:
                log.warning("Riccati RTI driver unavailable (%s): using HPIPM", exc)
        if self.native is None and o.compile and o.native and hpipm_available():
            try:
                self.native = NativeRti(
                    ocp, hessian, hpipm_mode, o.hpipm_iter_max, o.hpipm_tol,
                    o.hpipm_cond_stages, o.hpipm_ric_alg, o.hpipm_mu0,
                )
            except (RuntimeError, OSError) as exc:
                log.warning("native RTI driver unavailable (%s): using casadi.conic('hpipm')", exc)
        self.qp_name = "riccati" if isinstance(self.native, NativeRiccati) else "hpipm"
        if self.native is not None:
            self.compiled = True
            self.cache_key = self.native.cache_key
            self._cost_uncompiled = ocp.mapped_cost_function()
            return
        self._init_conic()

    def _init_conic(self) -> None:
        ocp = self.ocp
        spec = ocp.spec
        qp_fn = ocp.qp_function(str(self.options.hessian_mode))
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
                "rti-qp", CODEGEN_VERSION, spec, str(self.options.hessian_mode), ca.__version__,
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
            "hpipm": {
                "mode": str(self.options.hpipm_mode), "iter_max": self.options.hpipm_iter_max,
            },
        }
        if self.options.hpipm_mu0 > 0:
            qp_opts["hpipm"]["mu0"] = self.options.hpipm_mu0
        self.qp = ca.conic("nmpc_hpipm", "hpipm", {"h": H.sparsity(), "a": A.sparsity()}, qp_opts)
    def cost(self, w: np.ndarray, p: np.ndarray) -> float:
        """J(w, p)."""
        if self.native is not None:
            return float(self._cost_uncompiled(w, p))
        return float(self.cost_fn(w, p))

    def solve(self, w0: np.ndarray, p: np.ndarray) -> SolveResult:
        if self.native is not None:
            return self._solve_native(w0, p)
        t0 = time.perf_counter()
        w = np.array(w0, dtype=float)
        p_dm = ca.DM(p)
        iters = 0
        status = "rti"
        success = True
        for _ in range(self.options.sqp_iterations):
            H, q, A, lba, uba, lbx, ubx, _ = self.qp_data(w, p_dm)
            try:
                r = self.qp(h=H, g=q, a=A, lba=lba, uba=uba, lbx=lbx, ubx=ubx)
            except RuntimeError as exc:
                return SolveResult(np.full_like(w, np.nan), f"qp error: {exc}", False, iters,
                                   time.perf_counter() - t0, float("nan"))
            st = self.qp.stats()
            iters += int(st.get("iter_count", 0))
            if not st.get("success", False):
                success = False
                status = f"hpipm status {st.get('return_status')}"
                break
            w = w + np.asarray(r["x"]).ravel()
        cost = float(self.cost_fn(w, p_dm)) if success else float("nan")
        return SolveResult(w=w, status=status, success=success, iterations=iters,
                           solve_s=time.perf_counter() - t0, cost=cost)

    def _solve_native(self, w0: np.ndarray, p: np.ndarray) -> SolveResult:
        t0 = time.perf_counter()
        nat = self.native
        assert nat is not None
        np.copyto(nat.w, w0)
        np.copyto(nat.p, p)
        iters = 0
        status = 0
        info = nat.info
        for _ in range(self.options.sqp_iterations):
            status = nat.step()
            iters += int(info[1])
            if status != 0:
                break
        dt = time.perf_counter() - t0
        t_data, t_load, t_qp, t_cost = info[7:11].tolist()
        timers = (t_data, t_load, t_qp, t_cost)
        if status == 0:
            return SolveResult(nat.w.copy(), "rti", True, iters, dt, float(info[2]), timers)
        text = {1: "max iterations", 2: "min step", 3: "NaN", -1: "non-finite QP data",
                -2: "generated function failed"}
        why = f"{self.qp_name} status {status} ({text.get(status, '?')})"
        return SolveResult(nat.w.copy(), why, False, iters, dt, float("nan"), timers)


# ------------------------------------------------------------------ what runs
#: The back-ends by the name the station prints (``gcs check``, the preflight, ``gcs bench``,
#: summary.json): what :func:`backend_info` reports.
RICCATI_C = "compiled C Riccati"
HPIPM_C = "HPIPM (compiled C driver)"
HPIPM_CONIC = "HPIPM via casadi.conic (compiled QP data)"
HPIPM_UNCOMPILED = "HPIPM via casadi.conic (uncompiled CasADi functions)"
IPOPT = "IPOPT"
#: What the missing compiler costs, measured on the benchmark scenario (N = 20, `gcs bench`'s
#: closed loop, 2-core VM at load 5, issue 22): solve / whole-step medians in ms.
NO_COMPILER_COST = ("each control step ~5x slower (median 2.0 ms against 0.4 ms on the "
                    "benchmark scenario; the solve 1.5 ms against 0.13 ms)")


@dataclass(frozen=True)
class BackendInfo:
    """Which back-end a controller runs and where its compiled code is: ``name`` (one of
    RICCATI_C, HPIPM_C, HPIPM_CONIC, HPIPM_UNCOMPILED, IPOPT), ``library`` (the cached shared
    library in use, None when nothing compiled runs), ``cache_dir`` (where compiled code is
    cached: ``$NMPC_GCS_CACHE`` or ``~/.cache/nmpc-gcs``), ``warning`` ('' or what runs
    instead of the compiled step the configuration asked for, and what that costs)."""

    name: str
    library: str | None
    cache_dir: str
    warning: str = ""

    def describe(self) -> str:
        """One line: the back-end and its cached library (or that nothing is compiled)."""
        if self.library:
            return f"{self.name}, cached in {self.library}"
        return f"{self.name}, nothing compiled"

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def backend_info(backend: IpoptBackend | RtiBackend) -> BackendInfo:
    """What ``backend`` runs (see :class:`BackendInfo`)."""
    cache = str(codegen_cache.cache_dir())
    if not isinstance(backend, RtiBackend):
        return BackendInfo(IPOPT, None, cache)
    opts = backend.options
    if isinstance(backend.native, NativeRiccati):
        name = RICCATI_C
    elif backend.native is not None:
        name = HPIPM_C
    else:
        name = HPIPM_CONIC if backend.compiled else HPIPM_UNCOMPILED
    library = (str(codegen_cache.library_path("nmpc_rti", backend.cache_key))
               if backend.compiled else None)
    warning = ""
    if opts.compile and opts.native:
        wanted = RICCATI_C if opts.qp_solver == QpSolver.RICCATI else HPIPM_C
        if name != wanted:
            warning = (
                f"no C compiler (gcc/cc) on PATH: the NMPC runs {name} instead of the "
                f"{wanted} step, {NO_COMPILER_COST}; install gcc (the step is then compiled "
                f"once and cached in {cache})"
                if codegen_cache.find_compiler() is None
                else f"the {wanted} step could not be built (the log says why): the NMPC "
                f"runs {name}, slower per step"
            )
    return BackendInfo(name, library, cache, warning)
