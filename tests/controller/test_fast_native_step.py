"""The per-step arithmetic the Riccati driver does around its solve (``NativeRiccati.prepare``
and ``NativeRiccati.checks``, used by ``NmpcController.step`` on the default fast path).

h(x), g and V are checked against ``controller.lyapunov`` (the paper's formulas in numpy) on
random states and references, the wind-compensated h against its defining property
F h_w + S (v_b - R(psi)' w4) = F h + S v_b, the reference rows against
``controller.ocp.shift_yaw_branch`` of [eta_r, R(psi_r)' eta_r_dot], and the fallback checks'
data against numpy on the same w. The closed loop on the C path and on the numpy path
(the driver's helpers switched off) must give the same records.
"""

from __future__ import annotations

import ctypes

import numpy as np
import pytest

from controller.lyapunov import LbscGains, auxiliary_law, constraint_gradient, lyapunov_value
from controller.model import NU, NX, QuadModel, rotation
from controller.nmpc import NmpcConfig, NmpcController
from controller.obstacles import Obstacle
from controller.ocp import shift_yaw_branch
from controller.reference import RefSample
from controller.rti_riccati import NativeRiccati
from controller.simulate import simulate
from controller.trajectories import Circle, Trajectory, YawTangent

N = 20
PAPER = {"constraint_near_obstacles": "enforce", "infeasible_constraint": "fallback"}


@pytest.fixture(scope="module")
def scene() -> tuple[QuadModel, Trajectory, Obstacle]:
    ref = Trajectory(Circle((0.0, 0.0, 1.5), 2.0, 20.0, phase=0.0), YawTangent())
    ob = Obstacle((2.0, 0.0, 1.5), radius=0.3, safety_radius=0.8, name="sphere")
    return QuadModel(), ref, ob


@pytest.fixture(scope="module")
def ctrl(scene) -> NmpcController:  # noqa: ANN001
    model, _, ob = scene
    c = NmpcController(model, NmpcConfig(N=N, solver="fast", **PAPER), (ob,))
    assert isinstance(c._nat, NativeRiccati)  # the default fast path uses the C helpers
    return c


def _prepare(nat: NativeRiccati, x, eta, eta_dot, eta_ddot0, wind) -> tuple:  # noqa: ANN001
    p = np.zeros(nat.p.size)
    nat.aux_in[:] = np.r_[x, wind, eta_ddot0]
    nat.eta[:] = eta
    nat.eta_dot[:] = eta_dot
    nat.prepare(p.ctypes.data_as(ctypes.POINTER(ctypes.c_double)))
    return p, nat.aux_out.copy()


def _random_case(rng: np.random.Generator) -> tuple:
    x = np.r_[rng.normal(size=3) * 3, rng.uniform(-12, 12), rng.normal(size=4) * 1.5]
    eta = rng.normal(size=(N + 1, 4)) * 2
    eta[:, 3] = rng.uniform(-15, 15) + np.cumsum(rng.normal(size=N + 1) * 0.1)
    eta_dot = rng.normal(size=(N + 1, 4))
    eta_ddot0 = rng.normal(size=4)
    return x, eta, eta_dot, eta_ddot0


def test_h_g_v_equal_the_lyapunov_module_on_random_states(ctrl, scene):  # noqa: ANN001
    model = scene[0]
    gains = LbscGains()
    rng = np.random.default_rng(14)
    for _ in range(300):
        x, eta, eta_dot, eta_ddot0 = _random_case(rng)
        _, out = _prepare(ctrl._nat, x, eta, eta_dot, eta_ddot0, np.zeros(3))
        ref = RefSample(0.0, eta[0], eta_dot[0], eta_ddot0)
        h = auxiliary_law(x, ref, model, gains)
        g = constraint_gradient(x, ref, model, gains)
        V = lyapunov_value(x, ref, gains)
        scale = max(1.0, float(np.abs(h).max()), float(np.abs(g).max()), V)
        np.testing.assert_allclose(out[0:4], h, rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose(out[4:8], g, rtol=0, atol=1e-12 * scale)
        assert abs(out[8] - V) <= 1e-12 * scale
        assert abs(out[9] - float(g @ h)) <= 1e-12 * scale * scale
        assert abs(out[10] - float(np.abs(g) @ model.u_max)) <= 1e-12 * scale
        assert out[11] == float(bool((np.abs(h) > model.u_max).any()))


def test_wind_compensated_h_cancels_the_disturbance(ctrl, scene):  # noqa: ANN001
    model = scene[0]
    gains = LbscGains()
    rng = np.random.default_rng(7)
    for _ in range(100):
        x, eta, eta_dot, eta_ddot0 = _random_case(rng)
        wind = rng.normal(size=3) * 3
        _, out = _prepare(ctrl._nat, x, eta, eta_dot, eta_ddot0, wind)
        ref = RefSample(0.0, eta[0], eta_dot[0], eta_ddot0)
        h = auxiliary_law(x, ref, model, gains)
        w4 = np.r_[wind, 0.0]
        v_b = x[4:8]
        # the disturbed body acceleration under h_w equals the calm one under h
        lhs = model.F @ out[0:4] + model.S @ (v_b - rotation(x[3]).T @ w4)
        np.testing.assert_allclose(lhs, model.F @ h + model.S @ v_b, rtol=0, atol=1e-11)
        # g and V do not depend on the wind
        np.testing.assert_allclose(out[4:8], constraint_gradient(x, ref, model, gains),
                                   rtol=0, atol=1e-12 * max(1.0, float(np.abs(out[4:8]).max())))


def test_parameter_rows_are_the_reference_on_the_measured_yaw_branch(ctrl):  # noqa: ANN001
    rng = np.random.default_rng(3)
    offs = ctrl.ocp.param_offsets()
    for _ in range(50):
        x, eta, eta_dot, eta_ddot0 = _random_case(rng)
        wind = rng.normal(size=3)
        p, _ = _prepare(ctrl._nat, x, eta, eta_dot, eta_ddot0, wind)
        psi = eta[:, 3]
        c, s = np.cos(psi), np.sin(psi)
        rows = np.column_stack([eta, c * eta_dot[:, 0] + s * eta_dot[:, 1],
                                -s * eta_dot[:, 0] + c * eta_dot[:, 1], eta_dot[:, 2:4]])
        want = shift_yaw_branch(rows, float(x[3]))
        got = p[NX : NX + (N + 1) * NX].reshape(N + 1, NX)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
        assert abs(got[0, 3] - x[3]) <= np.pi + 1e-12
        np.testing.assert_array_equal(p[0:NX], x)
        np.testing.assert_array_equal(p[offs["wind"] : offs["wind"] + 3], wind)


def test_fallback_check_data_match_numpy(ctrl, scene):  # noqa: ANN001
    model = scene[0]
    nat = ctrl._nat
    rng = np.random.default_rng(5)
    off_g = ctrl.ocp.param_offsets()["g"]
    for trial in range(50):
        nat.w[:] = rng.normal(size=nat.w.size) * 0.8
        nat.p[:] = 0.0
        g_row, rhs = rng.normal(size=NU), float(rng.normal())
        nat.p[off_g : off_g + NU] = g_row
        nat.p[off_g + NU] = rhs
        if trial % 10 == 9:
            nat.w[rng.integers(nat.w.size)] = np.nan
        finite, excess, margin, box = nat.checks().tolist()
        assert finite == float(np.isfinite(nat.w).all())
        if not finite:
            continue
        inputs = nat.w.reshape(N, NU + NX)[:, :NU]
        assert excess == float((np.abs(inputs) - model.u_max).max())
        u0 = np.clip(inputs[0], -model.u_max, model.u_max)
        assert abs(margin - (float(g_row @ u0) - rhs)) <= 1e-14 * max(1.0, abs(rhs))
        assert abs(box - float(np.abs(g_row) @ model.u_max)) <= 1e-14


class _Keep:
    """Steps a controller for ``simulate`` and keeps its records."""

    def __init__(self, ctrl: NmpcController) -> None:
        self.ctrl, self.model = ctrl, ctrl.model
        self.records: list = []

    def step(self, x: np.ndarray, t: float, reference: Trajectory):  # noqa: ANN201
        rec = self.ctrl.step(x, t, reference)
        self.records.append(rec)
        return rec

    def reset(self) -> None:
        self.ctrl.reset()


@pytest.mark.parametrize("cfg", [PAPER, {}], ids=["paper", "release_relax"])
def test_closed_loop_on_the_c_path_equals_the_numpy_path(scene, cfg):  # noqa: ANN001
    model, ref, ob = scene
    x0 = np.array([3.5, 1.0, 0.5, 2.0, 0.0, 0.0, 0.0, 0.0])  # far start: h saturated, relaxed
    recs = {}
    for path in ("c", "numpy"):
        c = NmpcController(model, NmpcConfig(N=N, solver="fast", **cfg), (ob,))
        if path == "numpy":
            c._nat = None
        keep = _Keep(c)
        simulate(keep, ref, None, x0, 4.0, 0.05, obstacles=(ob,), substeps=4)
        recs[path] = keep.records
    modes = {r.constraint for r in recs["c"]}
    assert len(recs["c"]) == len(recs["numpy"]) >= 80
    for a, b in zip(recs["c"], recs["numpy"], strict=True):
        assert (a.constraint, a.fallback, a.fallback_reason, a.h_saturated) == (
            b.constraint, b.fallback, b.fallback_reason, b.h_saturated)
        np.testing.assert_allclose(a.u, b.u, rtol=0, atol=1e-9)
        np.testing.assert_allclose(a.h, b.h, rtol=0, atol=1e-12)
        assert abs(a.V - b.V) <= 1e-12 * max(1.0, b.V)
        assert abs(a.margin - b.margin) <= 1e-9 * max(1.0, abs(b.margin))
    assert "enforced" in modes
    if cfg:
        assert "relaxed" not in modes
    else:
        assert {"released", "relaxed"} & modes
