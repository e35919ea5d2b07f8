"""The controller says which solver back-end runs and where its compiled code is cached
(issue 22, item 6); without a C compiler that is a warning saying what it costs."""

from __future__ import annotations

from pathlib import Path

import pytest

from controller import codegen_cache, solvers
from controller.model import QuadModel
from controller.nmpc import NmpcConfig, NmpcController


def test_the_default_runs_the_compiled_riccati_step_from_the_cache() -> None:
    if codegen_cache.find_compiler() is None:
        pytest.skip("no C compiler on this machine")
    info = NmpcController(QuadModel(), NmpcConfig()).backend_info
    assert info.name == solvers.RICCATI_C == "compiled C Riccati"
    assert info.warning == ""
    assert info.library is not None and Path(info.library).is_file()
    assert Path(info.library).parent == Path(info.cache_dir) == codegen_cache.cache_dir()
    assert info.describe() == f"compiled C Riccati, cached in {info.library}"


def test_ipopt_and_an_uncompiled_choice_are_named_without_a_warning() -> None:
    ipopt = NmpcController(QuadModel(), NmpcConfig(solver="ipopt")).backend_info
    assert (ipopt.name, ipopt.library, ipopt.warning) == ("IPOPT", None, "")
    assert ipopt.describe() == "IPOPT, nothing compiled"
    off = NmpcController(QuadModel(), NmpcConfig(compile=False)).backend_info
    assert (off.name, off.library, off.warning) == (solvers.HPIPM_UNCOMPILED, None, "")


def test_without_a_compiler_the_slower_path_is_a_warning_with_its_cost(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("NMPC_GCS_CACHE", str(tmp_path))  # nothing cached either
    monkeypatch.setattr(codegen_cache, "find_compiler", lambda: None)
    ctrl = NmpcController(QuadModel(), NmpcConfig())
    info = ctrl.backend_info
    assert info.name == "HPIPM via casadi.conic (uncompiled CasADi functions)"
    assert info.library is None and info.cache_dir == str(tmp_path)
    assert info.warning.startswith("no C compiler (gcc/cc) on PATH: the NMPC runs HPIPM via "
                                   "casadi.conic (uncompiled CasADi functions) instead of the "
                                   "compiled C Riccati step, each control step ~5x slower")
    assert "install gcc" in info.warning and str(tmp_path) in info.warning
    assert list(tmp_path.iterdir()) == []
    assert ctrl.backend_info.as_dict() == {
        "name": info.name, "library": None, "cache_dir": str(tmp_path), "warning": info.warning,
    }
