"""The shared loader of the compiled RTI drivers (``controller.rti_driver``).

A cached library that does not load (here: a truncated file, as a crash mid-write leaves it)
is rebuilt once and then loads and solves; a library that cannot be built raises a
RuntimeError naming the driver. Each build runs in a fresh interpreter with its own cache
directory, so the file the test damages is never mapped in this process.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from controller import rti_driver
from controller.model import QuadModel
from controller.ocp import Ocp, make_spec

REPO = Path(__file__).resolve().parents[2]

_SPEC = dict(N=5, delta=0.05, Q=(1.0,) * 8, R=(0.1,) * 4, Q_terminal=(1.0,) * 8,
             rk4_substeps=1, max_obstacles=1, obstacle_k=5.0, stability_constraint=True,
             obstacle_cost=True)

_STEP = f"""
import logging
logging.basicConfig(level=logging.WARNING, format="LOG %(message)s")
from controller.model import QuadModel
from controller.ocp import Ocp, make_spec
from controller.rti_riccati import NativeRiccati
spec = make_spec(QuadModel(), **{_SPEC!r})
nat = NativeRiccati(Ocp(spec), 'project', 50, (1e-6, 1e-8, 1e-8, 1e-6))
print('STATUS', nat.step())
"""


def _run(cache: Path) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, NMPC_GCS_CACHE=str(cache), PYTHONPATH=str(REPO))
    return subprocess.run([sys.executable, "-c", _STEP], env=env, capture_output=True,
                          text=True, timeout=600)


def test_a_cached_library_that_does_not_load_is_rebuilt_once(tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    first = _run(cache)
    assert first.returncode == 0, first.stderr
    assert "STATUS 0" in first.stdout  # zero guess and parameters: a well-posed QP, solved
    libs = list(cache.glob("nmpc_rti_*.so"))
    assert len(libs) == 1
    good = libs[0].read_bytes()
    assert good[:4] == b"\x7fELF"
    libs[0].write_bytes(good[:64])  # a truncated ELF: dlopen refuses it

    second = _run(cache)
    assert second.returncode == 0, second.stderr
    assert "does not load" in second.stdout + second.stderr  # the warning of the rebuild
    assert "STATUS 0" in second.stdout
    assert libs[0].read_bytes()[:4] == b"\x7fELF" and libs[0].stat().st_size > 64


def test_a_library_that_cannot_be_built_names_the_driver(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("NMPC_GCS_CACHE", str(tmp_path / "cache"))
    ocp = Ocp(make_spec(QuadModel(), **_SPEC))  # type: ignore[arg-type]
    data_fn, cost_fn, graph_hash = rti_driver.rti_functions(ocp, "project")
    assert data_fn.name() == "nmpc_rti_data" and cost_fn.name() == "nmpc_rti_cost"
    assert len(graph_hash) == 64
    with pytest.raises(RuntimeError, match="^broken driver could not be built$"):
        rti_driver.load_driver(
            "broken driver", "k" + graph_hash[:8], [data_fn, cost_fn],
            {"broken.c": "this is not C;\n"},
        )
