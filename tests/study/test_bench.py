"""Smoke test of `gcs bench --quick`: the JSON has the documented structure and sane values.
No timing assertions (timings depend on the machine)."""

from __future__ import annotations

import json
import math

import pytest
from typer.testing import CliRunner

from gcs.cli import app


@pytest.mark.slow
def test_bench_quick_json(tmp_path):
    out = tmp_path / "bench.json"
    result = CliRunner().invoke(app, ["bench", "--quick", "--json", str(out)])
    assert result.exit_code == 0, result.output
    data = json.loads(out.read_text())

    keys = {"median_ms", "p99_ms", "max_ms", "mean_iters", "closed_loop_cost", "rmse",
            "fallbacks", "steps"}
    assert set(data["solvers"]) == {"ipopt", "do-mpc", "fast"}
    steps = data["scenario"]["steps"]
    for name, stats in data["solvers"].items():
        assert keys <= set(stats), name
        assert stats["steps"] == steps, name  # nobody diverged or stopped early
        for k in keys - {"fallbacks", "steps"}:
            assert math.isfinite(stats[k]) and stats[k] >= 0, (name, k)
        assert stats["min_ms"] <= stats["median_ms"] <= stats["p99_ms"] <= stats["max_ms"]
        assert stats["u_max_violations"] == 0, name
    assert data["solvers"]["fast"]["fallbacks"] == 0
    # the three solve the same OCP: the flown loops agree closely even over a short run
    c_ip = data["solvers"]["ipopt"]["closed_loop_cost"]
    for name in ("do-mpc", "fast"):
        assert data["solvers"][name]["closed_loop_cost"] == pytest.approx(c_ip, rel=0.02)
    assert set(data["speedup_median"]) == {"fast_vs_ipopt", "fast_vs_do_mpc"}
    assert all(v > 0 and math.isfinite(v) for v in data["speedup_median"].values())
    assert set(data["horizon_scaling"]["fast"]) == {"10", "20"}
    assert data["horizon_scaling"]["fast"]["20"] == data["solvers"]["fast"]["median_ms"]
    mach = data["machine"]
    assert {"cpu", "cores", "python", "casadi"} <= set(mach)
    assert "ipopt" in result.output and "horizon scaling" in result.output
    # each solver's back-end and cached library, named in the JSON and the output
    fast = data["solvers"]["fast"]["backend"]
    assert data["solvers"]["ipopt"]["backend"]["name"] == "IPOPT"
    assert fast["name"] in ("compiled C Riccati", "HPIPM via casadi.conic (uncompiled CasADi "
                            "functions)")  # the latter: no compiler, with the warning
    assert bool(fast["warning"]) == (fast["library"] is None)
    assert "ipopt: IPOPT, nothing compiled" in result.output
    where = f"cached in {fast['library']}" if fast["library"] else "nothing compiled"
    assert f"fast: {fast['name']}, {where}" in result.output
