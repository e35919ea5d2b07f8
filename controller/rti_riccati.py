"""Native real-time iteration with the size-specialised Riccati interior point QP solver.

The same iteration as ``controller.rti_native`` (CasADi-generated QP blocks, one full step,
the cost at the new point, all in one C call) with HPIPM replaced by ``rti_riccati.c`` next to
this file: a primal-dual interior point method (Mehrotra predictor-corrector) on the
stage-wise QP whose Newton systems are solved by a Riccati recursion, written for nx = 8,
nu = 4 and the horizon N as compile-time constants and compiled with ``-O3 -march=native``
(``codegen_cache.NATIVE_CFLAGS``; the cache key includes ``codegen_cache.cpu_id()``). It
solves the QP the HPIPM driver builds (input boxes, the one-sided (1d) row on u_0, no state
bounds), starts as HPIPM's cold start does (d = 0, slacks >= 0.1, lam = mu0 / t), stops on the
same four absolute residual tolerances and returns HPIPM's status codes (0 success,
1 iteration limit, 2 minimum step, 3 NaN; -1/-2 as the HPIPM driver), so
``controller.solvers.RtiBackend`` and the fallback checks treat both drivers identically.
No external library is linked (only libm).

The same library also does the controller's per-step work around the solve
(``NativeRiccati.prepare``: the state, reference rows and wind into p, and h(x), g, V, g'h and
the box's best g'u of ``controller.step.auxiliary_terms``; ``NativeRiccati.checks``: the data
of the fallback checks on the solution), so ``controller.nmpc`` needs no numpy arithmetic on
the hot path.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import casadi as ca
import numpy as np

from controller import codegen_cache
from controller.model import NU, NX
from controller.ocp import Ocp
from controller.rti_driver import (
    DOUBLE_P,
    PROBLEM_ARGTYPES,
    WORK_HEADER,
    DriverHandle,
    doubles,
    load_driver,
    problem_args,
    rti_functions,
)

#: Bump when the C driver changes.
DRIVER_VERSION = 9

_SOURCE = Path(__file__).with_name("rti_riccati.c")


def driver_source(N: int) -> str:
    """The C text of the driver for horizon N (the template with ``NH`` defined)."""
    return f"#define NH {int(N)}\n" + _SOURCE.read_text()


class NativeRiccati(DriverHandle):
    """ctypes handle on the compiled Riccati driver; the interface of
    ``controller.rti_native.NativeRti``: fill ``w``/``p``, call ``step()``, read ``w``/``info``."""

    def __init__(self, ocp: Ocp, hessian_mode: str, iter_max: int,
                 tol: tuple[float, float, float, float], mu0: float = 0.0) -> None:
        assert NX == 8 and NU == 4  # the solver is written for the paper's model sizes
        spec = ocp.spec
        data_fn, cost_fn, graph_hash = rti_functions(ocp, hessian_mode)
        source = driver_source(spec.N)
        self.cache_key = codegen_cache.structure_key(
            "rti-riccati", DRIVER_VERSION, source, WORK_HEADER, spec, hessian_mode, ca.__version__,
            codegen_cache.NATIVE_CFLAGS, codegen_cache.cpu_id(), graph_hash,
        )
        lib = load_driver(
            "Riccati RTI driver", self.cache_key, [data_fn, cost_fn],
            {"nmpc_ric_driver.c": source}, cflags=codegen_cache.NATIVE_CFLAGS,
        )
        dp = DOUBLE_P
        lib.nmpc_ric_set_aux.restype = None
        lib.nmpc_ric_set_aux.argtypes = [ctypes.c_void_p, ctypes.c_int, dp]
        lib.nmpc_ric_prepare.restype = ctypes.c_int
        lib.nmpc_ric_prepare.argtypes = [ctypes.c_void_p, dp, dp, dp, dp, dp]
        lib.nmpc_ric_checks.restype = None
        lib.nmpc_ric_checks.argtypes = [ctypes.c_void_p, dp, dp, dp]
        super().__init__(
            lib, "nmpc_ric", [*PROBLEM_ARGTYPES, ctypes.c_int, dp, ctypes.c_double],
            [*problem_args(ocp), int(iter_max), doubles(tol), float(mu0)],
            spec.nw, spec.np_, "Riccati RTI",
        )
        self._off_wind = ocp.param_offsets()["wind"]
        #: prepare's inputs: [x (8), wind ENU (3), eta_r_ddot(t) (4)], eta and eta_dot
        #: (N+1, 4) at t + delta k; outputs: [h (4), g (4), V, g'h, box best, h saturated]
        self.aux_in = np.zeros(15)
        self.eta = np.zeros((spec.N + 1, 4))
        self.eta_dot = np.zeros((spec.N + 1, 4))
        self.aux_out = np.zeros(12)
        #: checks' output: [w finite, max input excess, (1d) margin of clip(u0), box best]
        self.chk = np.zeros(4)
        self._aux_ptrs = (self.aux_in.ctypes.data_as(dp), self.eta.ctypes.data_as(dp),
                          self.eta_dot.ctypes.data_as(dp))
        self._aux_out_ptr = self.aux_out.ctypes.data_as(dp)
        self._chk_ptr = self.chk.ctypes.data_as(dp)
        self._prepare = self.lib.nmpc_ric_prepare
        self._checks = self.lib.nmpc_ric_checks
        self._has_aux = False

    def set_aux(self, law: np.ndarray) -> None:
        """Give the driver the auxiliary law's constants (66: -F^-1 S, F^-1, F^-1 S, F', each
        4 x 4 row-major, alpha1, alpha2; ``controller.step.LawConstants.flat``)."""
        arr = np.ascontiguousarray(law, dtype=float).reshape(-1)
        if arr.shape != (66,):
            raise ValueError(f"auxiliary-law constants must have 66 entries, got {arr.shape}")
        self.lib.nmpc_ric_set_aux(self._handle, self._off_wind, arr.ctypes.data_as(DOUBLE_P))
        self._has_aux = True

    def prepare(self, p_ptr: ctypes._Pointer) -> None:  # type: ignore[type-arg]
        """Fill ``aux_in``, ``eta`` and ``eta_dot`` first; writes x, the reference rows and the
        wind into the parameter vector at ``p_ptr`` (a c_double pointer) and ``aux_out``."""
        if not self._has_aux or self._prepare(self._handle, *self._aux_ptrs, p_ptr,
                                              self._aux_out_ptr):
            raise RuntimeError("Riccati driver: prepare called before set_aux")

    def checks(self) -> np.ndarray:
        """The fallback checks' data on ``w`` after a successful ``step`` against ``p``
        (the row the step imposed): ``chk``."""
        self._checks(self._handle, self._w_ptr, self._p_ptr, self._chk_ptr)
        return self.chk
