"""NmpcConfig's named options are StrEnums: their strings still work and become members, an
unknown one is refused with the allowed names, and the settings module stays light (no CasADi)
while controller.nmpc re-exports it."""

from __future__ import annotations

import dataclasses
import json
import re
import subprocess
import sys

import pytest

import controller.nmpc as nmpc
from controller.nmpc_config import (
    ConstraintNearObstacles,
    HessianMode,
    HpipmMode,
    InfeasibleConstraint,
    NmpcConfig,
    QpSolver,
    Solver,
    values,
)


def test_strings_become_members_and_keep_their_values() -> None:
    cfg = NmpcConfig(solver="ipopt", qp_solver="hpipm", hessian_mode="mirror",
                     hpipm_mode="robust", constraint_near_obstacles="enforce",
                     infeasible_constraint="fallback")
    assert (cfg.solver, cfg.qp_solver, cfg.hessian_mode, cfg.hpipm_mode) == (
        Solver.IPOPT, QpSolver.HPIPM, HessianMode.MIRROR, HpipmMode.ROBUST)
    assert cfg.constraint_near_obstacles is ConstraintNearObstacles.ENFORCE
    assert cfg.infeasible_constraint is InfeasibleConstraint.FALLBACK
    assert json.dumps(dataclasses.asdict(cfg)["solver"]) == '"ipopt"'
    assert dataclasses.replace(cfg, solver="fast").solver is Solver.FAST
    default = NmpcConfig()
    assert default.solver is Solver.FAST and default.qp_solver is QpSolver.RICCATI


@pytest.mark.parametrize(
    ("key", "value", "names"),
    [
        ("solver", "acados", "('fast', 'ipopt')"),
        ("qp_solver", "daqp", "('hpipm', 'riccati')"),
        ("hessian_mode", "exact", "('project', 'gauss_newton', 'mirror')"),
        ("hpipm_mode", "fastest", "('speed_abs', 'speed', 'balance', 'robust')"),
        ("constraint_near_obstacles", "off", "('release', 'enforce')"),
        ("infeasible_constraint", "skip", "('relax', 'fallback')"),
    ],
)
def test_an_unknown_name_is_refused_with_the_allowed_ones(key: str, value: str, names: str):
    expected = rf"^{key} must be one of {re.escape(names)}, got '{value}'$"
    with pytest.raises(ValueError, match=expected):
        NmpcConfig(**{key: value})
    assert str(names) == str(values(type(getattr(NmpcConfig(), key))))


def test_the_settings_are_light_and_re_exported() -> None:
    assert nmpc.NmpcConfig is NmpcConfig
    code = "import sys, controller.nmpc_config; print('casadi' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=60)
    assert out.stdout.strip() == "False"
