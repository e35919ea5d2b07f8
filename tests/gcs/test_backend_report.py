"""`gcs check`, the engine preflight and summary.json name the NMPC's solver back-end and
where its compiled code is cached; without a C compiler each says what runs instead and what
it costs (issue 22, item 6)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from fake_link import FakeLink

from controller import codegen_cache
from gcs.engine import FlightSession
from gcs.mission import load_mission

ROOT = Path(__file__).resolve().parents[2]
HOVER = ROOT / "missions" / "hover.toml"
UNCOMPILED = "HPIPM via casadi.conic (uncompiled CasADi functions)"


def _check(env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "gcs.cli", "check", str(HOVER)],
                          capture_output=True, text=True, timeout=180, cwd=ROOT, env=env)


def test_gcs_check_names_the_back_end_and_its_cache() -> None:
    if codegen_cache.find_compiler() is None:
        pytest.skip("no C compiler on this machine")
    out = _check(dict(os.environ))
    assert out.returncode == 0, out.stderr
    line = next(ln for ln in out.stdout.splitlines() if ln.startswith("NMPC back-end: "))
    assert line.startswith(f"NMPC back-end: compiled C Riccati, cached in "
                           f"{codegen_cache.cache_dir()}/nmpc_rti_")
    assert "WARNING" not in out.stdout


def test_gcs_check_without_gcc_warns_what_it_costs(tmp_path: Path) -> None:
    """PATH holds only the interpreter's directory (no gcc, no cc), the cache is empty."""
    env = {**os.environ, "PATH": str(Path(sys.executable).parent),
           "NMPC_GCS_CACHE": str(tmp_path / "cache")}
    out = _check(env)
    assert out.returncode == 0, out.stderr  # flown slower, never refused
    lines = out.stdout.splitlines()
    assert f"NMPC back-end: {UNCOMPILED}, nothing compiled" in lines
    warning = next(ln for ln in lines if ln.startswith("WARNING: no C compiler"))
    assert "~5x slower" in warning and "install gcc" in warning
    assert "mission valid" in out.stdout


def test_the_preflight_and_summary_name_the_back_end_and_warn_without_a_compiler(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("NMPC_GCS_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(codegen_cache, "find_compiler", lambda: None)
    s = FlightSession(load_mission(HOVER), "fake:", tmp_path / "run", time_scale=10.0,
                      link_factory=FakeLink)  # the real NMPC, built at preflight
    try:
        s.connect()
        report = s.preflight()
        checks = {c.name: c for c in report.checks}
        ready = checks["controller"]
        assert ready.ok and ready.detail.startswith("NMPC ready (")
        assert ready.detail.endswith(f" s): {UNCOMPILED}, nothing compiled")
        warn = checks["NMPC back-end"]
        assert not warn.ok and not warn.blocking
        assert warn.detail.startswith("no C compiler (gcc/cc) on PATH") and "~5x" in warn.detail
        assert report.ok  # a warning, not a refusal
        events = []
        while not s.events.empty():
            events.append(s.events.get_nowait())
        assert [(e.kind, e.severity) for e in events if e.message == warn.detail] == [
            ("controller", "warning")]
        summary, _, _ = s.write_summary("aborted", "test", report)
        assert summary["solver_backend"] == {
            "name": UNCOMPILED, "library": None, "cache_dir": str(tmp_path / "cache"),
            "warning": warn.detail,
        }
    finally:
        s.close()
