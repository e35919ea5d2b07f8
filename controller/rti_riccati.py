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
"""

from __future__ import annotations

import ctypes
import hashlib
from pathlib import Path

import casadi as ca
import numpy as np

from controller import codegen_cache
from controller.model import NU, NX
from controller.ocp import Ocp

#: Bump when the C driver changes.
DRIVER_VERSION = 7

_SOURCE = Path(__file__).with_name("rti_riccati.c")


def driver_source(N: int) -> str:
    """The C text of the driver for horizon N (the template with ``NH`` defined)."""
    return f"#define NH {int(N)}\n" + _SOURCE.read_text()


class NativeRiccati:
    """ctypes handle on the compiled Riccati driver; the interface of
    ``controller.rti_native.NativeRti``: fill ``w``/``p``, call ``step()``, read ``w``/``info``."""

    def __init__(self, ocp: Ocp, hessian_mode: str, iter_max: int,
                 tol: tuple[float, float, float, float], mu0: float = 0.0) -> None:
        assert NX == 8 and NU == 4  # the solver is written for the paper's model sizes
        spec = ocp.spec
        data_fn = ocp.stage_arrays_function(hessian_mode)
        cost_fn = ocp.mapped_cost_function()
        cost_fn = ca.Function("nmpc_rti_cost", [*cost_fn.mx_in()], cost_fn.call(cost_fn.mx_in()))
        graph = data_fn.serialize() + cost_fn.serialize()
        graph_hash = hashlib.sha256(graph.encode()).hexdigest()
        source = driver_source(spec.N)
        self.cache_key = codegen_cache.structure_key(
            "rti-riccati", DRIVER_VERSION, source, spec, hessian_mode, ca.__version__,
            codegen_cache.NATIVE_CFLAGS, codegen_cache.cpu_id(), graph_hash,
        )
        self.lib: ctypes.CDLL | None = None
        for rebuild in (False, True):  # a cached file that does not load is rebuilt once
            lib_path = codegen_cache.build_library(
                "nmpc_rti", self.cache_key, [data_fn, cost_fn], {"nmpc_ric_driver.c": source},
                cflags=codegen_cache.NATIVE_CFLAGS, rebuild=rebuild,
            )
            if lib_path is None:
                raise RuntimeError("Riccati RTI driver could not be built")
            try:
                self.lib = codegen_cache.load_library(lib_path)
                break
            except OSError:
                continue
        if self.lib is None:
            raise RuntimeError("Riccati RTI driver could not be loaded")
        dp = ctypes.POINTER(ctypes.c_double)
        self.lib.nmpc_ric_create.restype = ctypes.c_void_p
        self.lib.nmpc_ric_create.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_int, dp, dp,
                                             ctypes.c_int, dp, ctypes.c_double]
        self.lib.nmpc_ric_step.restype = ctypes.c_int
        self.lib.nmpc_ric_step.argtypes = [ctypes.c_void_p, dp, dp, dp]
        self.lib.nmpc_ric_free.restype = None
        self.lib.nmpc_ric_free.argtypes = [ctypes.c_void_p]
        u_max = np.ascontiguousarray(spec.u_max, dtype=float)
        R2 = np.ascontiguousarray(2 * spec.delta * np.array(spec.R), dtype=float)
        tol_arr = np.ascontiguousarray(tol, dtype=float)
        ng0 = 1 if spec.stability_constraint else 0
        handle = self.lib.nmpc_ric_create(
            spec.N, ng0, ocp.param_offsets()["g"], u_max.ctypes.data_as(dp),
            R2.ctypes.data_as(dp), int(iter_max), tol_arr.ctypes.data_as(dp), float(mu0),
        )
        if not handle:
            raise RuntimeError("Riccati RTI workspace allocation failed")
        self._handle = ctypes.c_void_p(handle)
        self._step = self.lib.nmpc_ric_step
        self._free = self.lib.nmpc_ric_free
        self.w = np.zeros(spec.nw)
        self.p = np.zeros(spec.np_)
        self.info = np.zeros(11)
        self._w_ptr = self.w.ctypes.data_as(dp)
        self._p_ptr = self.p.ctypes.data_as(dp)
        self._info_ptr = self.info.ctypes.data_as(dp)

    def step(self) -> int:
        """One RTI on ``self.w`` / ``self.p`` (fill them first); returns the status."""
        return int(self._step(self._handle, self._w_ptr, self._p_ptr, self._info_ptr))

    def __del__(self) -> None:
        handle = getattr(self, "_handle", None)
        if handle is not None and handle.value:
            self._free(handle)
            self._handle = None
