"""`gcs reproduce --quick`: files, schema, input bounds of the proposed controller, Theorem 1."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from typer.testing import CliRunner

from gcs.cli import app

REQUIRED = {
    "case": str,
    "controller": str,
    "horizon": (int, type(None)),
    "rmse_m": float,
    "max_err_m": float,
    "final_err_m": float,
    "yaw_rmse_rad": float,
    "min_clearance_m": list,
    "max_abs_u": list,
    "u_max": list,
    "u_max_violations": int,
    "fallbacks": int,
    "solve_ms_median": float,
    "solve_ms_p99": float,
    "diverged": bool,
}
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("reproduce")
    result = CliRunner().invoke(app, ["reproduce", "--quick", "--out", str(out)])
    assert result.exit_code == 0, result.output + repr(result.exception)
    return out, json.loads((out / "results.json").read_text())


@pytest.mark.slow
def test_results_json_schema(quick_run):
    _, payload = quick_run
    assert payload["solver"] in ("ipopt", "fast")
    rows = payload["rows"]
    assert {r["controller"] for r in rows} == {"lbsc", "nmpc", "lmpc"}
    assert {"obstacle"} <= {r["case"] for r in rows}
    for r in rows:
        for key, typ in REQUIRED.items():
            assert key in r, f"row misses {key}: {r}"
            assert isinstance(r[key], typ), f"{key} has type {type(r[key]).__name__}"
        assert len(r["max_abs_u"]) == 4 and len(r["u_max"]) == 4
        assert all(isinstance(v, float) for v in r["max_abs_u"] + r["u_max"])
        assert (r["horizon"] is None) == (r["controller"] == "lbsc")
    obstacle_rows = [r for r in rows if r["case"] == "obstacle"]
    assert all(len(r["min_clearance_m"]) == 1 for r in obstacle_rows)
    assert {(r["controller"], r["horizon"]) for r in obstacle_rows} == {
        ("lbsc", None), ("nmpc", 20), ("lmpc", 20)
    }


@pytest.mark.slow
def test_lmpc_respects_input_bounds(quick_run):
    _, payload = quick_run
    for r in payload["rows"]:
        if r["controller"] in ("lmpc", "lbsc"):
            assert r["u_max_violations"] == 0, r
            assert all(a <= b + 1e-9 for a, b in zip(r["max_abs_u"], r["u_max"], strict=True))
        assert not r["diverged"]


@pytest.mark.slow
def test_theorem1_at_zero_error_matches_hand_computation(quick_run):
    """2 m circle, period 20 s: etabar1 = 2*2pi/20, etabar2 = 2 (2pi/20)^2; S = diag(-2,-2,-3,-5),
    F = diag(2,2,3,5): sbar = 5, fbar = 1/2; at zero error l = etabar1, m = 0."""
    _, payload = quick_run
    w = 2 * math.pi / 20
    l, eb2 = 2 * w, 2 * w * w
    lhs = math.sqrt(2) * 0.5 * (5 * l + eb2 + 2 * math.sqrt(2) * l**2)
    t = payload["theorem1"]["obstacle"]
    assert t["zero_error_lhs"] == pytest.approx(lhs, rel=1e-3)
    assert t["zero_error_satisfied"] is False and t["satisfied"] is False
    assert t["margin"] == pytest.approx(1.0 - t["lhs"])


@pytest.mark.slow
def test_markdown_and_figures(quick_run):
    out, payload = quick_run
    md = (out / "results.md").read_text()
    for r in payload["rows"]:
        n = "–" if r["horizon"] is None else str(r["horizon"])
        assert f"| {r['case']} | {r['controller']} | {n} |" in md
    assert "Theorem 1" in md and "Discussion" in md
    cases = {r["case"] for r in payload["rows"]}
    for case in cases:
        for kind in ("topdown", "errors", "lyapunov", "inputs"):
            png = out / f"{case}_{kind}.png"
            assert png.exists(), png
            assert png.read_bytes()[:8] == PNG_MAGIC
            assert f"]({png.name})" in md


def test_bad_solver_is_rejected(tmp_path):
    result = CliRunner().invoke(app, ["reproduce", "--quick", "--solver", "nope",
                                      "--out", str(tmp_path)])
    assert result.exit_code == 2
    assert "--solver" in result.output
    assert not (tmp_path / "results.json").exists()
