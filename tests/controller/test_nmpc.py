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
from controller.model import QuadModel, rk4_step
from controller.model_casadi import rotation_casadi
from controller.nmpc import NmpcConfig, NmpcController
from controller.obstacles import Obstacle
from controller.trajectories import Circle, Trajectory, YawTangent

DELTA = 0.05
RADIUS, PERIOD, ALT = 2.0, 20.0, 1.5
OMEGA = 2 * math.pi / PERIOD
OBSTACLE = Obstacle((2.0, 0.0, 1.5), radius=0.3, safety_radius=0.8, name="sphere")
OFFSET = np.array([0.5, -0.5, 0.5])  # |OFFSET| = 0.87 m
#: The paper's formulation of (1d): enforced at every step, saturate(h) when infeasible.
PAPER = {"constraint_near_obstacles": "enforce", "infeasible_constraint": "fallback"}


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


def _circle_eta(phase: float):
    """eta_r(t) and its time derivative for the test circle (tangent yaw) starting at phase."""
    th = OMEGA * _t + phase
    eta = ca.vertcat(RADIUS * ca.cos(th), RADIUS * ca.sin(th), ALT, th + math.pi / 2)
    return eta, ca.jacobian(eta, _t)


_eta_r, _eta_r_dot = _circle_eta(0.0)


def vdot_function(model: QuadModel, gains: LbscGains, phase: float = 0.0) -> ca.Function:
    """(x, u, t) -> (dV/dt along f(x, u), V) by autodiff; yaw error wrapped with atan2."""
    eta_r, eta_r_dot = _circle_eta(phase)
    x, u = ca.SX.sym("x", 8), ca.SX.sym("u", 4)
    z1 = eta_r - x[0:4]
    z1[3] = ca.atan2(ca.sin(z1[3]), ca.cos(z1[3]))
    z2 = eta_r_dot - rotation_casadi(x[3]) @ x[4:8] + gains.alpha1 * z1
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
        ({"constraint_near_obstacles": "ignore"}, "constraint_near_obstacles"),
        ({"infeasible_constraint": "skip"}, "infeasible_constraint"),
        ({"release_potential": 0.0}, "release_potential"),
        ({"release_potential": 1.0}, "release_potential"),
        ({"relax_fraction": 1.0}, "relax_fraction"),
        ({"relax_fraction": 0.0}, "relax_fraction"),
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
    assert cfg.constraint_near_obstacles == "release" and cfg.infeasible_constraint == "relax"
    assert cfg.release_potential == 0.02 and cfg.relax_fraction == 0.5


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


def box_best(g: np.ndarray, u_max: np.ndarray) -> float:
    """max over the box |u_i| <= u_max_i of g'u (attained at u_i = sign(g_i) u_max_i)."""
    return float(np.abs(g) @ u_max)


@pytest.mark.parametrize("formulation", ["paper", "default"])
def test_solutions_respect_bounds_and_constraint_on_random_states(fast, model, reference,
                                                                  formulation):
    """Paper formulation: every non-fallback step meets (1d) (dV/dt(u0) <= dV/dt(h) by autodiff).
    Default: enforced steps likewise; relaxed steps meet g'u0 >= c max_box g'u; released steps
    only happen within the release radius of the obstacle."""
    from controller.lyapunov import constraint_gradient

    ctrl = fast if formulation == "default" else NmpcController(model, NmpcConfig(**PAPER),
                                                                [OBSTACLE])
    cfg = ctrl.config
    rng = np.random.default_rng(7)
    vdot = vdot_function(model, cfg.gains)
    seen = set()
    for _ in range(15):
        t = float(rng.uniform(0, 40))
        r = reference.sample(t)
        x = np.concatenate([r.eta + rng.normal(0, 0.3, 4), r.v_b + rng.normal(0, 0.3, 4)])
        ctrl.reset()
        rec = ctrl.step(x, t, reference)
        seen.add(rec.constraint)
        assert np.all(np.abs(rec.u) <= model.u_max)
        if rec.fallback:  # only allowed when the stability constraint cannot be met in the box
            assert formulation == "paper" and rec.h_saturated, rec.fallback_reason
            continue
        vd_u, V = (float(v) for v in vdot(x, rec.u, t))
        vd_h, _ = (float(v) for v in vdot(x, rec.h, t))
        if rec.constraint == "enforced":
            assert rec.margin >= -1e-6
            assert vd_u <= vd_h + 1e-6 * max(1.0, abs(vd_h))
        elif rec.constraint == "relaxed":
            g = constraint_gradient(x, r, model, cfg.gains)
            assert rec.h_saturated
            assert float(g @ rec.u) >= cfg.relax_fraction * box_best(g, model.u_max) - 1e-6
        else:
            assert rec.constraint == "released" and formulation == "default"
            release_radius = math.sqrt(OBSTACLE.safety_radius**2 + math.log(
                1 / cfg.release_potential - 1) / cfg.obstacle_k)
            ref_pos = reference.sample_many(t + DELTA * np.arange(cfg.N + 1)).eta[:, :3]
            near = min(np.min(OBSTACLE.distance_to_center(ref_pos)),
                       np.min(OBSTACLE.distance_to_center(rec.predicted_states[:, :3])))
            assert near < release_radius + 0.5  # (warm start vs solution: not the same points)
    assert "enforced" in seen
    ctrl.reset()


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
    """Paper scenario: 0.87 m off the reference start, obstacle on the path (the reference
    starts inside r_s). The NMPC (default: (1d) released near the obstacle) converges, respects
    u_max, keeps (1d) at every enforced step (V decreases at least as fast as under h at the
    first input), and stays outside the obstacle's physical radius."""
    n = 400  # one lap, 20 s; the reference reaches the obstacle again at t = 20 s
    records, states, fine = fly(fast, reference, model, start_state(reference), n)
    vdot = vdot_function(model, fast.config.gains)
    u = np.array([r.u for r in records])
    assert not any(r.fallback for r in records), [r.fallback_reason for r in records if r.fallback]
    assert np.all(np.abs(u) <= model.u_max)
    enforced = [r for r in records if r.constraint == "enforced"]
    assert {r.constraint for r in records} <= {"enforced", "released", "relaxed"}
    assert len(enforced) > n // 2 and any(r.constraint == "released" for r in records)
    assert min(r.margin for r in enforced) >= -1e-6
    for k, rec in enumerate(records):
        vd, V = (float(v) for v in vdot(states[k], rec.u, k * DELTA))
        assert pytest.approx(rec.V, rel=1e-9, abs=1e-12) == V
        if V > 1e-6 and rec.constraint == "enforced":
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


@pytest.mark.slow
def test_obstacle_margin_is_a_wider_safety_radius_and_keeps_the_vehicle_further_out(
    model, study_reference
):
    """obstacle_margin m flies exactly as r_s + m (same inputs, step for step), leaves the
    caller's obstacle as given, and on the study's obstacle case passes further out."""
    n = 160  # the obstacle is passed at t ~ 2-4 s
    m = 0.2
    wide = Obstacle(OBSTACLE.center, OBSTACLE.radius, OBSTACLE.safety_radius + m, name="wide")
    margin = NmpcController(model, NmpcConfig(obstacle_margin=m), [OBSTACLE])
    assert margin.obstacles == (OBSTACLE,)
    rec_m, _, fine_m = fly(margin, study_reference, model, X0_OBSTACLE, n)
    rec_w, _, _ = fly(NmpcController(model, NmpcConfig(), [wide]), study_reference, model,
                      X0_OBSTACLE, n)
    np.testing.assert_allclose([r.u for r in rec_m], [r.u for r in rec_w], rtol=0, atol=1e-9)
    assert [r.constraint for r in rec_m] == [r.constraint for r in rec_w]
    _, _, fine_0 = fly(NmpcController(model, NmpcConfig(), [OBSTACLE]), study_reference, model,
                       X0_OBSTACLE, n)
    clear_0 = float(np.min(OBSTACLE.clearance(fine_0)))
    clear_m = float(np.min(OBSTACLE.clearance(fine_m)))
    assert clear_m > clear_0 + 0.5 * m, (clear_0, clear_m)
    with pytest.raises(ValueError, match="obstacle_margin"):
        NmpcConfig(obstacle_margin=-0.1)


# ---------------------------------------------------------------- (1d) options: release / relax
STUDY_PHASE = -math.pi / 2  # the study's circle starts at (0, -2, 1.5), heading +x
X0_OBSTACLE = np.array([-0.5, -2.5, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0])  # 0.87 m off, at rest
X0_FAR = np.array([-2.5, -4.5, 0.5, 2.5, 0.0, 0.0, 0.0, 0.0])  # 3.67 m and 2.5 rad off
#: On the path saturate(h(x)) flies from X0_FAR (passed at t ~ 2 s, while h(x) is saturated
#: and (1d) has no solution in the input box).
PATH_OBSTACLE = Obstacle((-0.84, -3.76, 1.44), radius=0.3, safety_radius=0.8, name="on path")


@pytest.fixture(scope="module")
def study_reference() -> Trajectory:
    return Trajectory(Circle((0.0, 0.0, ALT), RADIUS, PERIOD, phase=STUDY_PHASE), YawTangent())


def position_errors(states: np.ndarray, reference) -> np.ndarray:
    ts = np.arange(len(states)) * DELTA
    return np.linalg.norm(states[:, :3] - reference.sample_many(ts).eta[:, :3], axis=1)


@pytest.mark.slow
@pytest.mark.parametrize("solver", ["fast", "ipopt"])
def test_release_avoids_the_obstacle_that_enforce_enters(model, study_reference, solver):
    """The study's obstacle case. With (1d) enforced at every step the vehicle cannot leave the
    reference, which runs through the sphere: it enters the physical radius (IPOPT) or grazes
    it. With (1d) released while the obstacle term is active it keeps clear, (1d) holds on every
    enforced step, re-engages once the obstacle is behind, and the loop converges."""
    n = 400
    enforce = NmpcController(model, NmpcConfig(solver=solver, constraint_near_obstacles="enforce"),
                             [OBSTACLE])
    _, _, fine_e = fly(enforce, study_reference, model, X0_OBSTACLE, n)
    release = NmpcController(model, NmpcConfig(solver=solver), [OBSTACLE])
    records, states, fine_r = fly(release, study_reference, model, X0_OBSTACLE, n)
    clear_enforce = float(np.min(OBSTACLE.clearance(fine_e)))
    clear_release = float(np.min(OBSTACLE.clearance(fine_r)))
    if solver == "ipopt":
        assert clear_enforce < 0.0  # the paper's formulation enters the physical radius
    assert clear_enforce < 0.05
    assert clear_release > 0.5
    modes = [r.constraint for r in records]
    assert not any(r.fallback for r in records)
    assert np.all(np.abs([r.u for r in records]) <= model.u_max)
    released = [k for k, m in enumerate(modes) if m == "released"]
    assert released, "the obstacle term never released (1d)"
    # released only around the obstacle pass (the reference is at the sphere at t = 5 s) ...
    assert 1.0 < released[0] * DELTA < 5.0 and 5.0 < released[-1] * DELTA < 9.0
    # ... and enforced again right after: the OA -> TT switch runs under (1d)
    after = modes[released[-1] + 1 :]
    assert after and set(after) <= {"enforced", "relaxed"} and after.count("enforced") > 200
    tol = 1e-6
    for r in records:
        if r.constraint == "enforced":
            assert r.margin >= -tol * max(1.0, abs(float(r.h @ r.h))), r.margin
    vdot = vdot_function(model, release.config.gains, phase=STUDY_PHASE)
    for k in range(released[-1] + 1, n):
        vd, V = (float(v) for v in vdot(states[k], records[k].u, k * DELTA))
        if V > 1e-6:
            assert vd < 0.0, (k, vd, V)
    err = position_errors(states, study_reference)
    assert err[-1] < 0.01 and np.max(err[-100:]) < 0.02


@pytest.mark.slow
@pytest.mark.parametrize("solver", ["fast", "ipopt"])
def test_relax_far_start_never_falls_back_and_v_decreases(model, study_reference, solver):
    """The study's far start (h(x) saturated, (1d) infeasible in the box), N = 5. The paper's
    formulation falls back to saturate(h) for ~120 steps; "relax" optimises on every step,
    stays in the box, gets within (1 - c) of the steepest decrease of V the box allows on the
    relaxed steps (dV/dt by autodiff), has dV/dt < 0 at the first input on every step, V
    (nearly) monotone while relaxed, and converges."""
    n = 400
    paper = NmpcController(model, NmpcConfig(N=5, solver=solver, **PAPER), [])
    rec_p, _, _ = fly(paper, study_reference, model, X0_FAR, n)
    assert sum(r.fallback for r in rec_p) > 50
    ctrl = NmpcController(model, NmpcConfig(N=5, solver=solver), [])
    records, states, _ = fly(ctrl, study_reference, model, X0_FAR, n)
    c = ctrl.config.relax_fraction
    assert not any(r.fallback for r in records), [r.fallback_reason for r in records if r.fallback]
    assert np.all(np.abs([r.u for r in records]) <= model.u_max)
    relaxed = [k for k, r in enumerate(records) if r.constraint == "relaxed"]
    assert len(relaxed) > 50 and {r.constraint for r in records} <= {"relaxed", "enforced"}
    vdot = vdot_function(model, ctrl.config.gains, phase=STUDY_PHASE)
    V = np.array([r.V for r in records])
    for k, rec in enumerate(records):
        t = k * DELTA
        vd, V_k = (float(v) for v in vdot(states[k], rec.u, t))
        assert V_k == pytest.approx(V[k], rel=1e-9, abs=1e-12)
        if V_k > 1e-6:
            assert vd < 0.0, (k, vd, V_k)
        if rec.constraint == "relaxed":
            assert rec.h_saturated and rec.margin < 0
            # dV/dt = a - g'u is affine in u: its minimum over the box is at a vertex
            vd_zero = float(vdot(states[k], np.zeros(4), t)[0])
            vertices = [np.array(s) * model.u_max for s in np.ndindex(2, 2, 2, 2)]
            vd_best = min(float(vdot(states[k], 2 * v - model.u_max, t)[0]) for v in vertices)
            assert vd <= vd_best + (1 - c) * (vd_zero - vd_best) + 1e-6 * abs(vd_best)
            assert V[k + 1] <= V[k] * (1 + 1e-2)
        else:
            assert rec.margin >= -1e-6 * max(1.0, abs(vd))
    assert V[-1] < 1e-4 * V[0]
    assert position_errors(states, study_reference)[-1] < 0.01


@pytest.mark.slow
@pytest.mark.parametrize("solver", ["fast", "ipopt"])
def test_relax_avoids_the_obstacle_that_the_fallback_flies_into(model, study_reference, solver):
    """Far start with an obstacle on the way: the paper's fallback flies saturate(h(x)) while
    (1d) is infeasible, which ignores the obstacle and enters it; "relax" keeps optimising (the
    obstacle cost stays in charge) and passes outside the physical radius, with (1d) enforced
    at every step and with the default release as well."""
    n = 200
    runs = {}
    for name, kw in (("paper", PAPER), ("relax", {"constraint_near_obstacles": "enforce"}),
                     ("default", {})):
        ctrl = NmpcController(model, NmpcConfig(N=5, solver=solver, **kw), [PATH_OBSTACLE])
        records, _, fine = fly(ctrl, study_reference, model, X0_FAR, n)
        runs[name] = (records, float(np.min(PATH_OBSTACLE.clearance(fine))))
    rec_paper, clear_paper = runs["paper"]
    assert clear_paper < 0.0
    assert sum(r.fallback for r in rec_paper) > 50
    for name in ("relax", "default"):
        records, clearance = runs[name]
        assert clearance > 0.05, (name, clearance)
        assert sum(r.fallback for r in records) <= 1, name
        assert np.all(np.abs([r.u for r in records]) <= model.u_max)
    assert not any(r.fallback for r in runs["relax"][0])
    assert any(r.constraint == "relaxed" for r in runs["relax"][0])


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


def test_infeasible_stability_constraint_falls_back(model, reference):
    """Paper formulation: far from the reference h(x) is far outside the box and g'u0 >= g'h
    has no solution with |u0| <= u_max: the step must return saturate(h), flagged."""
    from controller.lyapunov import constraint_gradient

    ctrl = NmpcController(model, NmpcConfig(**PAPER), [OBSTACLE])
    x = np.array([9.0, -8.0, 6.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    t = 10.0  # reference at (-2, 0, 1.5), far from the obstacle
    rec = ctrl.step(x, t, reference)
    g = constraint_gradient(x, reference.sample(t), model, ctrl.config.gains)
    assert float(g @ rec.h) > box_best(g, model.u_max)  # (1d) infeasible in the box
    assert rec.h_saturated
    assert rec.fallback and rec.constraint == "enforced"
    np.testing.assert_allclose(rec.u, saturate(rec.h, model.u_max))
    assert rec.margin < 0  # the saturated law cannot meet (1d) either


@pytest.mark.parametrize("solver", ["fast", "ipopt"])
def test_infeasible_stability_constraint_is_relaxed(fast, ipopt, model, reference, solver):
    """Default: the same state gives an optimised input (no fallback) inside the box with
    g'u0 >= c * max_box g'u, i.e. dV/dt(u0) within (1 - c) of the steepest decrease the box
    allows (dV/dt = a(x, t) - g'u, checked by autodiff), and the record says 'relaxed'."""
    from controller.lyapunov import constraint_gradient

    ctrl = fast if solver == "fast" else ipopt
    ctrl.reset()
    x = np.array([9.0, -8.0, 6.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    t = 10.0  # reference at (-2, 0, 1.5): obstacle avoidance inactive, nothing released
    rec = ctrl.step(x, t, reference)
    g = constraint_gradient(x, reference.sample(t), model, ctrl.config.gains)
    best = box_best(g, model.u_max)
    assert not rec.fallback, rec.fallback_reason
    assert rec.constraint == "relaxed"
    assert np.all(np.abs(rec.u) <= model.u_max)
    c = ctrl.config.relax_fraction
    assert float(g @ rec.u) >= c * best - 1e-6 * best
    assert rec.margin == pytest.approx(float(g @ (rec.u - rec.h)))
    assert rec.margin < 0  # honest: measured against the true h
    vdot = vdot_function(model, ctrl.config.gains)
    u_best = np.sign(g) * model.u_max
    vd_u, vd_best = float(vdot(x, rec.u, t)[0]), float(vdot(x, u_best, t)[0])
    vd_zero = float(vdot(x, np.zeros(4), t)[0])
    assert vd_u <= vd_best + (1 - c) * (vd_zero - vd_best) + 1e-6 * abs(vd_best)
    ctrl.reset()


def test_release_rule_is_the_potential_threshold(model, reference):
    """obstacle_avoidance_active: J_oa / lambda = 1 / (1 + exp(-k d)) >= release_potential at
    the measured position, the warm start or the reference. Probe positions just inside and
    outside the radius where the paper's sigmoid equals the threshold (solved here from the
    formula), for a sphere and a vertical cylinder (z ignored)."""
    cfg = NmpcConfig(release_potential=0.05)
    sphere = Obstacle((5.0, 5.0, 2.0), 0.3, 0.8)
    pole = Obstacle((5.0, 5.0, 0.0), 0.3, 0.8, shape="cylinder")
    ctrl = NmpcController(model, cfg, [sphere])
    N = cfg.N
    far = np.array([-20.0, -20.0, 1.0])

    def sigmoid(dist: float) -> float:
        d = sphere.safety_radius**2 - dist**2
        return 1.0 / (1.0 + math.exp(-cfg.obstacle_k * d))

    lo, hi = 0.8, 3.0  # bisection on the potential itself
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if sigmoid(mid) > cfg.release_potential else (lo, mid)
    radius = lo
    assert sigmoid(radius) == pytest.approx(cfg.release_potential, rel=1e-6)

    def probe(dist: float, where: str, dz: float = 0.0) -> bool:
        p = np.array([5.0 + dist, 5.0, 2.0 + dz])
        x = np.r_[far, np.zeros(5)]
        x_ref = np.tile(np.r_[far, np.zeros(5)], (N + 1, 1))
        w0 = np.tile(np.r_[np.zeros(4), far, np.zeros(5)], N)
        if where == "measured":
            x[0:3] = p
        elif where == "warm start":
            w0[(N - 1) * 12 + 4 : (N - 1) * 12 + 7] = p  # the last predicted state x_N
        else:
            x_ref[N, 0:3] = p
        return ctrl.obstacle_avoidance_active(x, x_ref, w0)

    for where in ("measured", "warm start", "reference"):
        assert probe(radius - 1e-3, where), where
        assert not probe(radius + 1e-3, where), where
        assert not probe(radius - 1e-3, where, dz=0.5)  # sphere: 3-D distance
    ctrl.set_obstacles([pole])
    assert probe(radius - 1e-3, "measured", dz=7.0)  # cylinder: horizontal distance only
    assert not probe(radius + 1e-3, "measured", dz=7.0)
    ctrl.set_obstacles([])
    assert not probe(0.0, "measured")
    no_cost = NmpcController(model, NmpcConfig(solver="ipopt", obstacle_cost=False), [sphere])
    x = np.r_[sphere.center, np.zeros(5)]
    rec = no_cost.step(x, 0.0, reference)
    assert rec.constraint != "released"  # no obstacle term, nothing to release for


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
