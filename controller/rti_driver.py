"""What the two compiled RTI drivers share: their CasADi functions, the build-and-load of the
library, and the ctypes handle on its workspace.

Both ``controller.rti_native`` (HPIPM) and ``controller.rti_riccati`` (the size-specialised
Riccati solver) compile one shared library from the generated QP blocks
``nmpc_rti_data(w, p)`` (``Ocp.stage_arrays_function``), the cost ``nmpc_rti_cost(w, p)``
(``Ocp.mapped_cost_function``) and a C driver, cached by ``controller.codegen_cache``. The
driver's C interface, with its own symbol prefix ``P``:

- ``P_create(...) -> void *`` a workspace (arguments are the driver's own), NULL on failure;
- ``P_step(ws, w, p, info) -> int`` one real-time iteration on ``w`` in place against ``p``,
  with 11 doubles of solver statistics into ``info``; returns the solver's status;
- ``P_free(ws)``.

The drivers' common C (the generated functions' work arrays) is ``rti_work.h`` next to this
file: :func:`load_driver` puts this folder on the include path, and :data:`WORK_HEADER`, its
text, belongs in each driver's cache key.

Pure: imports nothing outside ``controller``.
"""

from __future__ import annotations

import ctypes
import hashlib
import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from controller import codegen_cache
from controller.ocp import Ocp

log = logging.getLogger("controller.nmpc")

#: ctypes type of a ``double *`` argument.
DOUBLE_P = ctypes.POINTER(ctypes.c_double)
#: Length of the ``info`` statistics vector ``P_step`` writes.
INFO_LEN = 11
_HERE = Path(__file__).resolve().parent
#: The text of ``rti_work.h`` (``#include "rti_work.h"`` in a driver's C).
WORK_HEADER = (_HERE / "rti_work.h").read_text()


def rti_functions(ocp: Ocp, hessian_mode: str) -> tuple[ca.Function, ca.Function, str]:
    """The generated functions a driver is compiled with: ``nmpc_rti_data`` (stage arrays for
    ``hessian_mode``), ``nmpc_rti_cost`` (the cost J(w, p)), and the SHA-256 of their serialized
    graphs (part of the cache key: a changed formulation builds a new library)."""
    data_fn = ocp.stage_arrays_function(hessian_mode)
    cost_fn = ocp.mapped_cost_function()
    cost_fn = ca.Function("nmpc_rti_cost", [*cost_fn.mx_in()], cost_fn.call(cost_fn.mx_in()))
    graph = data_fn.serialize() + cost_fn.serialize()
    return data_fn, cost_fn, hashlib.sha256(graph.encode()).hexdigest()


#: ctypes types of :func:`problem_args`.
PROBLEM_ARGTYPES: tuple[Any, ...] = (ctypes.c_int, ctypes.c_int, ctypes.c_int, DOUBLE_P, DOUBLE_P)


def doubles(values: Any) -> Any:
    """A ``double *`` to a contiguous float copy of ``values`` (the pointer keeps it alive)."""
    return np.ascontiguousarray(values, dtype=float).ctypes.data_as(DOUBLE_P)


def problem_args(ocp: Ocp) -> list[Any]:
    """The first arguments of both drivers' ``P_create``: the horizon N, the number of (1d)
    rows on u_0 (1 with the stability constraint, else 0), the offset of its gradient g in p,
    u_max (4) and 2 delta diag(R) (4, the input Hessian)."""
    spec = ocp.spec
    return [
        spec.N,
        1 if spec.stability_constraint else 0,
        ocp.param_offsets()["g"],
        doubles(spec.u_max),
        doubles(2 * spec.delta * np.array(spec.R)),
    ]


def load_driver(
    what: str,
    key: str,
    fns: Sequence[ca.Function],
    sources: dict[str, str],
    **build: Any,
) -> ctypes.CDLL:
    """Build (or take from the cache) the library ``nmpc_rti``/``key`` from ``fns`` and the C
    ``sources`` (file name -> text; they may include ``rti_work.h``) and load it; ``build``:
    further ``codegen_cache.build_library`` arguments (include/lib dirs, libs, flags). The
    caller's ``key`` must cover :data:`WORK_HEADER`. A cached file
    that does not load is rebuilt once. RuntimeError naming ``what`` if it cannot be built or
    loaded."""
    build["include_dirs"] = [*build.get("include_dirs", ()), str(_HERE)]
    for rebuild in (False, True):
        lib_path = codegen_cache.build_library(
            "nmpc_rti", key, fns, sources, rebuild=rebuild, **build
        )
        if lib_path is None:
            raise RuntimeError(f"{what} could not be built")
        try:
            return codegen_cache.load_library(lib_path)
        except OSError as exc:
            log.warning("cached %s does not load (%s)", lib_path, exc)
    raise RuntimeError(f"{what} could not be loaded")


class DriverHandle:
    """A driver's workspace and its step buffers: fill :attr:`w` (the decision vector, length
    ``spec.nw``) and :attr:`p` (the parameters, ``spec.np_``), call :meth:`step`, read ``w``
    and :attr:`info`. The workspace is freed with the handle.

    ``create_args``: the arguments of ``<prefix>_create`` after its ``argtypes`` were set
    from ``create_argtypes``; ``what`` names the driver in errors."""

    def __init__(
        self,
        lib: ctypes.CDLL,
        prefix: str,
        create_argtypes: Sequence[Any],
        create_args: Sequence[Any],
        nw: int,
        np_: int,
        what: str,
    ) -> None:
        self.lib = lib
        create = getattr(lib, f"{prefix}_create")
        create.restype = ctypes.c_void_p
        create.argtypes = list(create_argtypes)
        self._step = getattr(lib, f"{prefix}_step")
        self._step.restype = ctypes.c_int
        self._step.argtypes = [ctypes.c_void_p, DOUBLE_P, DOUBLE_P, DOUBLE_P]
        self._free = getattr(lib, f"{prefix}_free")
        self._free.restype = None
        self._free.argtypes = [ctypes.c_void_p]
        handle = create(*create_args)
        if not handle:
            raise RuntimeError(f"{what} workspace allocation failed")
        self._handle: ctypes.c_void_p | None = ctypes.c_void_p(handle)
        self.w = np.zeros(int(nw))
        self.p = np.zeros(int(np_))
        self.info = np.zeros(INFO_LEN)
        self._w_ptr = self.w.ctypes.data_as(DOUBLE_P)
        self._p_ptr = self.p.ctypes.data_as(DOUBLE_P)
        self._info_ptr = self.info.ctypes.data_as(DOUBLE_P)

    def step(self) -> int:
        """One RTI on ``self.w`` / ``self.p`` (fill them first); returns the status."""
        return int(self._step(self._handle, self._w_ptr, self._p_ptr, self._info_ptr))

    def __del__(self) -> None:
        handle = getattr(self, "_handle", None)
        if handle is not None and handle.value:
            self._free(handle)
            self._handle = None
