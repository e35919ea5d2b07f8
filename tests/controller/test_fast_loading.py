"""The fast path binds HPIPM/BLASFEO to the CasADi wheel's copies, whatever LD_LIBRARY_PATH says.

A decoy directory holds libraries with the same sonames (byte copies of the wheel's files, so
they would load and run: exactly the silent case of issue 14). Each check runs in a fresh
interpreter, because the dynamic loader reads LD_LIBRARY_PATH at process start.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

from controller import codegen_cache

# the fast path needs the CasADi wheel's HPIPM and a C compiler (README: gcc is required):
# without them these tests fail loudly instead of skipping

REPO = Path(__file__).resolve().parents[2]

_MAPS = """
def mapped(word):
    return sorted({l.split()[-1] for l in open('/proc/self/maps') if word in l and '/' in l})
"""

_BUILD = _MAPS + """
from controller.model import QuadModel
from controller.ocp import Ocp, make_spec
from controller.rti_native import NativeRti
spec = make_spec(QuadModel(), N=5, delta=0.05, Q=(1.0,) * 8, R=(0.1,) * 4, Q_terminal=(1.0,) * 8,
                 rk4_substeps=1, max_obstacles=1, obstacle_k=5.0, stability_constraint=True,
                 obstacle_cost=True)
"""


def _decoy(tmp_path: Path) -> Path:
    hpipm, blasfeo = codegen_cache.casadi_hpipm_files()  # type: ignore[misc]
    decoy = tmp_path / "decoy"
    decoy.mkdir()
    shutil.copy(hpipm, decoy / "libhpipm.so")
    shutil.copy(blasfeo, decoy / "libblasfeo.so.0")
    return decoy


def _run(code: str, decoy: Path, cache: Path) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, LD_LIBRARY_PATH=str(decoy), NMPC_GCS_CACHE=str(cache),
               PYTHONPATH=str(REPO))
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                          timeout=300)


def test_decoy_on_ld_library_path_is_effective_for_a_plain_soname_load(tmp_path):
    """Control: a bare-soname dlopen in that environment really picks the decoy."""
    decoy = _decoy(tmp_path)
    out = _run(_MAPS + "import ctypes\nctypes.CDLL('libhpipm.so')\nprint(mapped('libhpipm'))",
               decoy, tmp_path / "cache")
    assert out.returncode == 0, out.stderr
    assert str(decoy) in out.stdout


def test_fast_path_loads_the_wheel_copies_despite_a_decoy(tmp_path):
    decoy = _decoy(tmp_path)
    hpipm, blasfeo = codegen_cache.casadi_hpipm_files()  # type: ignore[misc]
    code = _BUILD + """
nat = NativeRti(Ocp(spec), 'project', 'speed', 50, (1e-6, 1e-8, 1e-8, 1e-6))
print('BOUND', nat.hpipm_file, nat.blasfeo_file)
print('MAPPED', mapped('libhpipm') + mapped('libblasfeo'))
print('STATUS', nat.step())
"""
    out = _run(code, decoy, tmp_path / "cache")
    assert out.returncode == 0, out.stderr
    lines = {ln.split(" ", 1)[0]: ln.split(" ", 1)[1] for ln in out.stdout.splitlines()}
    bound = lines["BOUND"].split()
    assert [os.path.realpath(b) for b in bound] == [str(hpipm), str(blasfeo)]
    assert str(decoy) not in lines["MAPPED"]  # the decoy was never even mapped
    assert lines["STATUS"] == "0"  # zero guess and parameters: a well-posed QP, solved
    # the compiled driver carries DT_RPATH (searched before LD_LIBRARY_PATH), not RUNPATH
    lib = next((tmp_path / "cache").glob("nmpc_rti_*.so"))
    dyn = subprocess.run(["readelf", "-d", str(lib)], capture_output=True, text=True).stdout
    if dyn:  # readelf is binutils, present wherever gcc is
        assert "(RPATH)" in dyn and "(RUNPATH)" not in dyn


def test_identity_check_refuses_a_foreign_hpipm_already_in_the_process(tmp_path):
    """If a decoy got into the process first, the driver binds to it: start-up must refuse."""
    decoy = _decoy(tmp_path)
    code = _BUILD + """
import ctypes
ctypes.CDLL('libblasfeo.so.0', mode=ctypes.RTLD_GLOBAL)
ctypes.CDLL('libhpipm.so', mode=ctypes.RTLD_GLOBAL)
try:
    NativeRti(Ocp(spec), 'project', 'speed', 50, (1e-6, 1e-8, 1e-8, 1e-6))
except RuntimeError as exc:
    print('REFUSED', exc)
else:
    print('ACCEPTED')
"""
    out = _run(code, decoy, tmp_path / "cache")
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("REFUSED"), out.stdout
    assert str(decoy) in out.stdout
