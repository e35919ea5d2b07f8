"""The NMPC of controller.nmpc checked against a converged NLP solver, automatic
differentiation of V, and the closed loop on the model.

The reference (2 m circle at 1.5 m, period 20 s, tangent yaw) is also written here as a CasADi
expression of t, so dV/dt along the flow comes from CasADi autodiff, not from the code under test.
"""

from __future__ import annotations

import logging
import math

import casadi as ca
import numpy as np
import pytest

from controller import codegen_cache
from controller.lbsc import LbscController
from controller.lyapunov import LbscGains, auxiliary_law, saturate
from controller.model import QuadModel, rk4_step, rotation_casadi
from controller.nmpc import NmpcConfig, NmpcController
from controller.obstacles import Obstacle
from controller.trajectories import Circle, Trajectory, YawTangent

DELTA = 0.05
RADIUS, PERIOD, ALT = 2.0, 20.0, 1.5
OMEGA = 2 * math.pi / PERIOD
OBSTACLE = Obstacle((2.0, 0.0, 1.5), radius=0.3, safety_radius=0.8, name="sphere")
OFFSET = np.array([0.5, -0.5, 0.5])  # |OFFSET| = 0.87 m


@pytest.fixture(scope="module")
def model() -> QuadModel:
    return QuadModel()  # S = diag(-2, -2, -3, -5), F = diag(2, 2, 3, 5), u_max = 1


@pytest.fixture(scope="module")
def reference() -> Trajectory:
    return Trajectory(Circle((0.0, 0.0, ALT), RADIUS, PERIOD, phase=0.0), YawTangent())


@pytest.fixture(scope="module")
def fast(model) -> NmpcController:
    return NmpcController(model, NmpcConfig(solver="fast"), [OBSTACLE])


@pytest.fixture(scope="module")
def fast_conic(model) -> NmpcController:
    """The fast path through casadi.conic('hpipm') (the fallback when the native driver
    cannot be built)."""
    return NmpcController(model, NmpcConfig(solver="fast", native_driver=False), [OBSTACLE])


@pytest.fixture(scope="module")
def ipopt(model) -> NmpcController:
    return NmpcController(model, NmpcConfig(solver="ipopt"), [OBSTACLE])


def start_state(reference) -> np.ndarray:
    r0 = reference.sample(0.0)
    return np.concatenate([r0.eta + np.r_[OFFSET, 0.0], np.zeros(4)])


# ---------------------------------------------------------------- independent V(x, t) in CasADi
_t = ca.SX.sym("t")
_th = OMEGA * _t
_eta_r = ca.vertcat(RADIUS * ca.cos(_th), RADIUS * ca.sin(_th), ALT, _th + math.pi / 2)
_eta_r_dot = ca.jacobian(_eta_r, _t)


def vdot_function(model: QuadModel, gains: LbscGains) -> ca.Function:
    """(x, u, t) -> (dV/dt along f(x, u), V) by autodiff; yaw error wrapped with atan2."""
    x, u = ca.SX.sym("x", 8), ca.SX.sym("u", 4)
    z1 = _eta_r - x[0:4]
    z1[3] = ca.atan2(ca.sin(z1[3]), ca.cos(z1[3]))
    z2 = _eta_r_dot - rotation_casadi(x[3]) @ x[4:8] + gains.alpha1 * z1
    V = 0.5 * ca.dot(z1, z1) + 0.5 * ca.dot(z2, z2)
    f = ca.vertcat(rotation_casadi(x[3]) @ x[4:8], ca.DM(model.S) @ x[4:8] + ca.DM(model.F) @ u)
    vdot = ca.jacobian(V, x) @ f + ca.jacobian(V, _t)
    return ca.Function("vdot", [x, u, _t], [vdot, V])


def test_casadi_reference_is_the_library_reference(reference):
    f = ca.Function("eta", [_t], [_eta_r, _eta_r_dot])
    for t in (0.0, 3.3, 17.0, 31.4):
        e, ed = (np.array(v).ravel() for v in f(t))
        s = reference.sample(t)
        np.testing.assert_allclose(s.eta[:3], e[:3], atol=1e-12)
        assert abs(math.remainder(s.eta[3] - e[3], 2 * math.pi)) < 1e-9
        np.testing.assert_allclose(s.eta_dot, ed, atol=1e-12)


# ---------------------------------------------------------------- configuration
@pytest.mark.parametrize(
    "kwargs, word",
    [
        ({"N": 0}, "N"),
        ({"delta": 0.0}, "delta"),
        ({"delta": -0.1}, "delta"),
        ({"Q": (1, 1, 1, 1, 1, 1, 1, -1)}, "Q"),
        ({"Q": (1, 1, 1)}, "Q"),
        ({"R": (0.1, 0.1, 0.0, 0.1)}, "R"),
        ({"solver": "snopt"}, "solver"),
        ({"deadline_s": 0.0}, "deadline_s"),
        ({"rk4_substeps": 0}, "rk4_substeps"),
        ({"hessian_mode": "exact"}, "hessian_mode"),
    ],
)
def test_config_rejects_bad_values(kwargs, word):
    with pytest.raises(ValueError, match=word):
        NmpcConfig(**kwargs)


def test_config_defaults():
    cfg = NmpcConfig()
    assert cfg.N == 20 and cfg.delta == 0.05
    assert cfg.Q_terminal == cfg.Q == (10.0, 10.0, 10.0, 1.0, 1.0, 1.0, 1.0, 1.0)
    assert cfg.R == (0.1,) * 4


def test_too_many_obstacles_rejected(fast):
    with pytest.raises(ValueError, match="max_obstacles"):
        fast.set_obstacles([OBSTACLE] * (fast.config.max_obstacles + 1))


# ---------------------------------------------------------------- fast path vs converged IPOPT
INSTANCES = [
    # (state, t): the offset start (0.87 m from the obstacle centre, stability constraint active)
    ("offset start", None, 0.0),
    # inside the safety radius, 0.52 m from the obstacle centre, moving along the path
    ("near obstacle", np.array([2.3, 0.35, 1.75, math.pi / 2, 0.5, 0.0, 0.0, 0.3]), 0.5),
    # away from the obstacle, yaw and velocity errors
    ("yaw error", np.array([0.1, 2.1, 1.4, 3.0, 0.5, 0.0, 0.0, 0.3]), 5.0),
]


@pytest.mark.parametrize("driver", ["native", "conic"])
@pytest.mark.parametrize("name, state, t", INSTANCES, ids=[i[0] for i in INSTANCES])
def test_fast_fixed_point_is_the_ipopt_optimum(fast, fast_conic, ipopt, reference, name, state,
                                                t, driver):
    """One real-time iteration is one Gauss-Newton SQP step, so a single fast step is not the
    converged optimum. Repeating the step at the same (x, t) (warm start = previous solution,
    no shift) iterates SQP to its fixed point, which must be the KKT point IPOPT converges to:
    this checks the QP data (gradient, Jacobians, bounds, constraint) of the fast path."""
    x = start_state(reference) if state is None else state
    fast = fast if driver == "native" else fast_conic
    ipopt.reset()
    fast.reset()
    ref_rec = ipopt.step(x, t, reference)
    assert not ref_rec.fallback, ref_rec.fallback_reason
    for _ in range(25):
        rec = fast.step(x, t, reference)
        assert not rec.fallback, rec.fallback_reason
    np.testing.assert_allclose(rec.u, ref_rec.u, atol=2e-4)
    assert rec.cost == pytest.approx(ref_rec.cost, rel=1e-5)
    # the fast path's predicted trajectory obeys the model: compare with a fine integration
    for k in range(fast.config.N):
        x_next = rk4_step(rec.predicted_states[k], rec.predicted_inputs[k], DELTA, fast.model, 16)
        np.testing.assert_allclose(rec.predicted_states[k + 1], x_next, atol=1e-4)
    fast.reset()


@pytest.mark.parametrize(
    "kwargs",
    [{"stability_constraint": False}, {"obstacle_cost": False}, {"max_obstacles": 0}, {"N": 1}],
    ids=["no-stability-constraint", "no-obstacle-cost", "zero-obstacle-slots", "N=1"],
)
def test_structural_variants_reach_the_ipopt_optimum(model, reference, kwargs):
    """Each structural switch (no constraint row, no obstacle term, no slots, one stage) builds
    a different problem and driver; the fast path's fixed point must still be IPOPT's."""
    obstacles = [OBSTACLE] if kwargs.get("max_obstacles", 4) else []
    fast_v = NmpcController(model, NmpcConfig(solver="fast", **kwargs), obstacles)
    ipopt_v = NmpcController(model, NmpcConfig(solver="ipopt", **kwargs), obstacles)
    x, t = INSTANCES[1][1], INSTANCES[1][2]
    ref_rec = ipopt_v.step(x, t, reference)
    for _ in range(25):
        rec = fast_v.step(x, t, reference)
    assert not rec.fallback and not ref_rec.fallback
    np.testing.assert_allclose(rec.u, ref_rec.u, atol=2e-4)
    assert rec.cost == pytest.approx(ref_rec.cost, rel=1e-5)


def test_solutions_respect_bounds_and_constraint_on_random_states(fast, model, reference):
    rng = np.random.default_rng(7)
    vdot = vdot_function(model, fast.config.gains)
    for _ in range(15):
        t = float(rng.uniform(0, 40))
        r = reference.sample(t)
        x = np.concatenate([r.eta + rng.normal(0, 0.3, 4), r.v_b + rng.normal(0, 0.3, 4)])
        fast.reset()
        rec = fast.step(x, t, reference)
        assert np.all(np.abs(rec.u) <= model.u_max)
        if rec.fallback:  # only allowed when the stability constraint cannot be met in the box
            assert rec.h_saturated, rec.fallback_reason
            continue
        assert rec.margin >= -1e-6
        vd_u, V = (float(v) for v in vdot(x, rec.u, t))
        vd_h, _ = (float(v) for v in vdot(x, rec.h, t))
        assert vd_u <= vd_h + 1e-6 * max(1.0, abs(vd_h))
    fast.reset()


def test_constraint_reduction_matches_autodiff(model, reference):
    """margin = z2'RF(u0 - h) equals dV/dt(x, h) - dV/dt(x, u0) (autodiff of the independent V),
    so margin >= 0 <=> dV/dt(x, u0) <= dV/dt(x, h)."""
    from controller.lyapunov import constraint_margin

    gains = LbscGains()
    vdot = vdot_function(model, gains)
    rng = np.random.default_rng(3)
    agree = 0
    for _ in range(200):
        t = float(rng.uniform(0, 60))
        x = np.concatenate([rng.uniform(-3, 3, 3), rng.uniform(-math.pi, math.pi, 1),
                            rng.uniform(-1.5, 1.5, 4)])
        u0 = rng.uniform(-1, 1, 4)
        r = reference.sample(t)
        h = auxiliary_law(x, r, model, gains)
        margin = constraint_margin(u0, x, r, model, gains)
        vd_u = float(vdot(x, u0, t)[0])
        vd_h = float(vdot(x, h, t)[0])
        assert margin == pytest.approx(vd_h - vd_u, abs=1e-9 * max(1.0, abs(vd_h)))
        if abs(margin) > 1e-9:
            assert (margin >= 0) == (vd_u <= vd_h)
            agree += 1
    assert agree > 150


# ---------------------------------------------------------------- closed loop
def fly(controller, reference, model, x0, n_steps, substeps=8):
    """Closed loop on the model with a fine RK4 plant; returns records, states, fine positions."""
    controller.reset()
    x = x0.copy()
    records, states, fine = [], [], [x0[:3].copy()]
    for k in range(n_steps):
        rec = controller.step(x, k * DELTA, reference)
        records.append(rec)
        states.append(x.copy())
        for _ in range(substeps):
            x = rk4_step(x, rec.u, DELTA / substeps, model)
            fine.append(x[:3].copy())
    return records, np.array(states), np.array(fine)


def stage_cost(x, u, t, reference, cfg: NmpcConfig):
    e = x - reference.sample(t).state
    e[3] = math.remainder(e[3], 2 * math.pi)
    oa = cfg.obstacle_lambda / (1 + math.exp(-cfg.obstacle_k * (
        OBSTACLE.safety_radius**2 - float(OBSTACLE.distance_to_center(x[:3])) ** 2)))
    return float(e @ np.diag(cfg.Q) @ e + oa + u @ np.diag(cfg.R) @ u)


@pytest.mark.slow
def test_closed_loop_offset_start_with_obstacle(fast, ipopt, model, reference):
    """Paper scenario: 0.87 m off the reference start, obstacle on the path. The proposed NMPC
    converges, respects u_max, keeps (1d) at every step (V decreases at least as fast as under h
    at the first input), and stays outside the obstacle's physical radius."""
    n = 400  # one lap, 20 s; the reference reaches the obstacle again at t = 20 s
    records, states, fine = fly(fast, reference, model, start_state(reference), n)
    vdot = vdot_function(model, fast.config.gains)
    u = np.array([r.u for r in records])
    assert not any(r.fallback for r in records), [r.fallback_reason for r in records if r.fallback]
    assert np.all(np.abs(u) <= model.u_max)
    assert min(r.margin for r in records) >= -1e-6
    for k, rec in enumerate(records):
        vd, V = (float(v) for v in vdot(states[k], rec.u, k * DELTA))
        assert pytest.approx(rec.V, rel=1e-9, abs=1e-12) == V
        if V > 1e-6:
            assert vd < 0.0, (k, vd, V)
    clearance = np.min(OBSTACLE.clearance(fine))
    assert clearance > 0.0
    # converged once the obstacle is behind: tracking error on t in [10, 17] s
    ts = np.arange(n) * DELTA
    ref_pos = reference.sample_many(ts).eta[:, :3]
    err = np.linalg.norm(states[:, :3] - ref_pos, axis=1)
    assert np.max(err[(ts >= 10) & (ts <= 17)]) < 0.02
    assert err[0] == pytest.approx(np.linalg.norm(OFFSET))

    # the converged solver flies the same loop at (almost) the same closed-loop cost
    rec_ip, states_ip, _ = fly(ipopt, reference, model, start_state(reference), n)
    cost_fast = sum(stage_cost(states[k], u[k], k * DELTA, reference, fast.config)
                    for k in range(n))
    cost_ip = sum(stage_cost(states_ip[k], rec_ip[k].u, k * DELTA, reference, ipopt.config)
                  for k in range(n))
    assert cost_fast == pytest.approx(cost_ip, rel=0.02)


def test_yaw_branch_does_not_matter(fast, reference):
    """The same physical state with yaw +- 2 pi gives the same command (wrap-safe yaw error)."""
    t = 27.0  # second lap: the unwrapped reference yaw is > 2 pi
    r = reference.sample(t)
    x = np.concatenate([r.eta + np.array([0.2, -0.1, 0.1, 0.3]), r.v_b])
    out = []
    for turns in (-1, 0, 1, 2):
        xs = x.copy()
        xs[3] = math.remainder(x[3], 2 * math.pi) + 2 * math.pi * turns
        fast.reset()
        out.append(fast.step(xs, t, reference).u)
    for u in out[1:]:
        np.testing.assert_allclose(u, out[0], atol=1e-8)
    fast.reset()


def test_obstacle_parameters_change_the_solution_without_rebuild(model, reference, monkeypatch):
    import controller.nmpc as nmpc_module

    ctrl = NmpcController(model, NmpcConfig(solver="fast"), [])
    x = np.array([1.9, -0.9, 1.5, math.pi / 2, 0.6, 0.0, 0.0, 0.3])
    t = 19.0  # reference at (1.9, -0.6): heading into the obstacle
    u_free = ctrl.step(x, t, reference).u

    def no_rebuild(*a, **kw):
        raise AssertionError("the problem was rebuilt")

    monkeypatch.setattr(nmpc_module, "Ocp", no_rebuild)
    monkeypatch.setattr(nmpc_module, "RtiBackend", no_rebuild)
    ctrl.reset()
    ctrl.set_obstacles([OBSTACLE])
    u_obs = ctrl.step(x, t, reference).u
    assert np.max(np.abs(u_free - u_obs)) > 1e-2
    # and an obstacle 30 m away changes nothing (no overflow in the sigmoid, no NaN)
    ctrl.reset()
    ctrl.set_obstacles([Obstacle((30.0, -20.0, 1.5), 0.3, 0.8)])
    rec = ctrl.step(x, t, reference)
    assert not rec.fallback
    ctrl.reset()
    ctrl.set_obstacles([])
    np.testing.assert_allclose(rec.u, ctrl.step(x, t, reference).u, atol=1e-9)


# ---------------------------------------------------------------- fallback
def test_deadline_miss_returns_saturated_h(model, reference):
    ctrl = NmpcController(model, NmpcConfig(solver="fast", deadline_s=1e-9), [OBSTACLE])
    x = start_state(reference)
    for k in range(3):
        rec = ctrl.step(x, k * DELTA, reference)
        assert rec.fallback and rec.fallback_reason == "deadline"
        np.testing.assert_allclose(rec.u, saturate(rec.h, model.u_max))
        assert rec.h_saturated == bool(np.any(np.abs(rec.h) > model.u_max))
        assert np.all(np.abs(rec.u) <= model.u_max)
    assert ctrl.fallback_count == 3


def test_ipopt_deadline_miss_returns_saturated_h(model, reference):
    ctrl = NmpcController(model, NmpcConfig(solver="ipopt", deadline_s=1e-6), [OBSTACLE])
    rec = ctrl.step(start_state(reference), 0.0, reference)
    assert rec.fallback and rec.fallback_reason
    np.testing.assert_allclose(rec.u, saturate(rec.h, model.u_max))


def test_infeasible_stability_constraint_falls_back(fast, model, reference):
    """Far from the reference h(x) is far outside the box and g'u0 >= g'h has no solution
    with |u0| <= u_max: the step must return saturate(h), flagged."""
    x = np.array([9.0, -8.0, 6.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    fast.reset()
    rec = fast.step(x, 0.0, reference)
    assert rec.h_saturated
    assert rec.fallback
    np.testing.assert_allclose(rec.u, saturate(rec.h, model.u_max))
    assert rec.margin < 0  # the saturated law cannot meet (1d) either
    fast.reset()


def test_nonfinite_state_gives_zero_command(fast, reference):
    x = start_state(reference)
    x[2] = np.nan
    rec = fast.step(x, 0.0, reference)
    assert rec.fallback and "non-finite" in rec.fallback_reason
    np.testing.assert_array_equal(rec.u, np.zeros(4))
    with pytest.raises(ValueError, match="8 entries"):
        fast.step(np.zeros(6), 0.0, reference)


# ---------------------------------------------------------------- codegen cache
def test_cache_key_changes_with_structure_and_is_reused(model, tmp_path, monkeypatch):
    monkeypatch.setenv("NMPC_GCS_CACHE", str(tmp_path))
    calls: list[list[str]] = []
    real_run = codegen_cache.subprocess.run

    def spy(cmd, *a, **kw):
        calls.append(cmd)
        return real_run(cmd, *a, **kw)

    monkeypatch.setattr(codegen_cache.subprocess, "run", spy)
    a = NmpcController(model, NmpcConfig(N=3, solver="fast"))
    assert a.backend.compiled and len(calls) == 1
    assert codegen_cache.library_path("nmpc_rti", a.backend.cache_key).exists()
    b = NmpcController(model, NmpcConfig(N=3, solver="fast"))
    assert b.backend.cache_key == a.backend.cache_key and len(calls) == 1  # reused
    c = NmpcController(model, NmpcConfig(N=4, solver="fast"))
    assert c.backend.cache_key != a.backend.cache_key and len(calls) == 2  # rebuilt
    d = NmpcController(model, NmpcConfig(N=3, delta=0.1, solver="fast"))
    assert d.backend.cache_key not in (a.backend.cache_key, c.backend.cache_key)
    assert len(calls) == 3
    e = NmpcController(model.scaled(1.5), NmpcConfig(N=3, solver="fast"))
    assert e.backend.cache_key != a.backend.cache_key and len(calls) == 4


def test_corrupt_cached_library_is_rebuilt(model, reference, tmp_path, monkeypatch):
    monkeypatch.setenv("NMPC_GCS_CACHE", str(tmp_path))
    first = NmpcController(model, NmpcConfig(N=3, solver="fast"))
    lib = codegen_cache.library_path("nmpc_rti", first.backend.cache_key)
    u_ok = first.step(start_state(reference), 0.0, reference).u
    lib.unlink()  # a new file (the loaded one stays mapped), as a crash mid-copy would leave
    lib.write_bytes(b"not an ELF file")
    again = NmpcController(model, NmpcConfig(N=3, solver="fast"))
    assert again.backend.native is not None  # rebuilt, not silently degraded
    np.testing.assert_allclose(again.step(start_state(reference), 0.0, reference).u, u_ok)


def test_no_compiler_falls_back_to_uncompiled(model, reference, tmp_path, monkeypatch, caplog):
    monkeypatch.setenv("NMPC_GCS_CACHE", str(tmp_path))
    monkeypatch.setattr(codegen_cache, "find_compiler", lambda: None)
    with caplog.at_level(logging.WARNING, logger="controller.nmpc"):
        plain = NmpcController(model, NmpcConfig(N=3, solver="fast"))
    assert not plain.backend.compiled
    assert any("no C compiler" in r.message for r in caplog.records)
    monkeypatch.undo()
    monkeypatch.setenv("NMPC_GCS_CACHE", str(tmp_path))
    built = NmpcController(model, NmpcConfig(N=3, solver="fast"))
    assert built.backend.compiled
    x = start_state(reference)
    # both solve the same QP (HPIPM through casadi.conic vs the native driver), to QP tolerance
    np.testing.assert_allclose(plain.step(x, 0.0, reference).u, built.step(x, 0.0, reference).u,
                               atol=1e-4)


# ---------------------------------------------------------------- LBSC-only controller
def test_lbsc_controller_is_saturated_h_and_tracks(model, reference):
    ctrl = LbscController(model, LbscGains())
    r0 = reference.sample(0.0)
    x0 = np.concatenate([r0.eta + np.array([0.2, -0.2, 0.1, 0.0]), np.zeros(4)])
    rec = ctrl.step(x0, 0.0, reference)
    assert rec.status == "lbsc" and not rec.fallback
    np.testing.assert_allclose(rec.u, saturate(auxiliary_law(x0, r0, model, LbscGains()),
                                               model.u_max))
    assert rec.predicted_states.shape == (21, 8) and rec.predicted_inputs.shape == (20, 4)
    records, states, _ = fly(ctrl, reference, model, x0, 200, substeps=4)
    assert all(np.all(np.abs(r.u) <= model.u_max) for r in records)
    ref_pos = reference.sample_many(np.arange(200) * DELTA).eta[:, :3]
    assert np.linalg.norm(states[-1, :3] - ref_pos[-1]) < 0.02  # no obstacle given: converges
