"""The reworked fast path against the recorded pre-issue-14 path, and its new step parameters.

``data/fast_path_recorded.npz`` holds four closed loops flown with the fast path as it was
before issue 14 (see ``data/record_fast_path.py``). Replaying the recorded states in order
(each step warm-started from the previous one, as in flight) with the pre-issue-14 HPIPM
settings (``hpipm_mu0=0``: the mode's default barrier) must give the same u_k and the same
(1d) mode on every step: the reworked Python around the solve and the wind-extended OCP (zero
wind) change no number. Every u_k must satisfy |u| <= u_max and, where (1d) is enforced,
g'(u_0 - h) >= 0 - against the physics of ``controller.lyapunov``, not the controller's report.

The new default barrier start (``hpipm_mu0=1e-2``) legitimately changes u: HPIPM stops at its
tolerances (1e-6), and with the input Hessian 2 delta R = 0.01 that leaves u_0 up to ~6e-3 from
the exact QP solution for either setting. So the default is checked against the exact solution
of the same QPs (solved to 1e-11): its median, p90 and max distance must be no larger than the
old setting's.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from controller.lbsc import LbscController
from controller.lyapunov import LbscGains, auxiliary_law, constraint_gradient, lyapunov_value
from controller.model import QuadModel
from controller.nmpc import NmpcConfig, NmpcController
from controller.obstacles import Obstacle
from controller.reference import RefSample
from controller.simulate import simulate
from controller.solvers import RtiBackend, RtiOptions
from controller.step import LawConstants, auxiliary_terms
from controller.trajectories import Circle, Hover, Trajectory, YawFixed, YawTangent

DATA = Path(__file__).with_name("data") / "fast_path_recorded.npz"
RUNS = {
    "paper": {"constraint_near_obstacles": "enforce", "infeasible_constraint": "fallback"},
    "defaults": {},
    "far_relax": {},
    "far_fallback": {"infeasible_constraint": "fallback"},
}
#: |u_new - u_recorded| bound, relative to u_max (= 1 here). The numbers of the QP are the same
#: operations as before, so the difference is expected to be 0; 1e-9 leaves room for libm/BLAS.
U_TOL = 1e-9


@pytest.fixture(scope="module")
def recorded() -> dict[str, np.ndarray]:
    return dict(np.load(DATA))


@pytest.fixture(scope="module")
def scene() -> tuple[QuadModel, Trajectory, Obstacle]:
    ref = Trajectory(Circle((0.0, 0.0, 1.5), 2.0, 20.0, phase=0.0), YawTangent())
    ob = Obstacle((2.0, 0.0, 1.5), radius=0.3, safety_radius=0.8, name="sphere")
    return QuadModel(), ref, ob


@pytest.mark.parametrize("name", list(RUNS))
@pytest.mark.parametrize("pass_batch", [False, True])
def test_replay_matches_recorded_inputs(recorded, scene, name, pass_batch):
    model, ref, ob = scene
    cfg = NmpcConfig(N=20, solver="fast", hpipm_mu0=0.0, qp_solver="hpipm", **RUNS[name])
    ctrl = NmpcController(model, cfg, (ob,))
    gains = LbscGains()
    offsets = cfg.delta * np.arange(cfg.N + 1)
    xs, ts = recorded[f"{name}_x"], recorded[f"{name}_t"]
    for k, (x, t) in enumerate(zip(xs, ts, strict=True)):
        batch = ref.sample_many(t + offsets) if pass_batch else None
        rec = ctrl.step(x, t, ref, ref_batch=batch)
        u_rec = recorded[f"{name}_u"][k]
        assert np.max(np.abs(rec.u - u_rec)) <= U_TOL * float(np.max(model.u_max)), (name, k)
        assert rec.constraint == recorded[f"{name}_mode"][k], (name, k)
        assert rec.fallback == bool(recorded[f"{name}_fallback"][k]), (name, k)
        # physics, independently of the controller's report
        assert np.all(np.abs(rec.u) <= model.u_max)
        r0 = ref.sample(t)
        h = auxiliary_law(x, r0, model, gains)
        g = constraint_gradient(x, r0, model, gains)
        if rec.constraint == "enforced" and not rec.fallback:
            tol = cfg.margin_tol * max(1.0, abs(float(g @ h)), float(np.abs(g) @ model.u_max))
            assert float(g @ (rec.u - h)) >= -tol, (name, k)


@pytest.mark.parametrize("name", ["paper", "far_relax"])
def test_default_barrier_start_is_at_least_as_accurate_on_the_recorded_qps(recorded, scene,
                                                                           name):
    model, ref, ob = scene
    ctrl = NmpcController(model, NmpcConfig(N=20, solver="fast", qp_solver="hpipm",
                                            **RUNS[name]), (ob,))
    assert ctrl.config.hpipm_mu0 == 1e-2
    qps: list[tuple[np.ndarray, np.ndarray]] = []
    inner = ctrl.backend.solve

    def spy(w0, p):  # noqa: ANN001, ANN202
        qps.append((w0.copy(), p.copy()))
        return inner(w0, p)

    ctrl.backend.solve = spy
    gains = LbscGains()
    for x, t in zip(recorded[f"{name}_x"], recorded[f"{name}_t"], strict=True):
        rec = ctrl.step(x, t, ref)
        assert not rec.fallback
        assert np.all(np.abs(rec.u) <= model.u_max)
        if rec.constraint == "enforced":
            r0 = ref.sample(t)
            h, g = auxiliary_law(x, r0, model, gains), constraint_gradient(x, r0, model, gains)
            tol = 1e-6 * max(1.0, abs(float(g @ h)), float(np.abs(g) @ model.u_max))
            assert float(g @ (rec.u - h)) >= -tol
    solvers = {
        "exact": RtiOptions(hpipm_tol=(1e-11,) * 4, hpipm_iter_max=200, hpipm_mode="robust",
                            qp_solver="hpipm"),
        "old": RtiOptions(hpipm_mu0=0.0, qp_solver="hpipm"),
        "new": RtiOptions(hpipm_mu0=1e-2, qp_solver="hpipm"),
    }
    u0 = {}
    for key, opts in solvers.items():
        nat = RtiBackend(ctrl.ocp, opts).native
        assert nat is not None
        rows = []
        for w0, p in qps:
            nat.w[:] = w0
            nat.p[:] = p
            assert nat.step() == 0, key
            rows.append(nat.w[:4].copy())
        u0[key] = np.array(rows)
    err = {k: np.max(np.abs(u0[k] - u0["exact"]), axis=1) for k in ("old", "new")}
    # measured: old median 1.3e-4 / 6.6e-5, p90 8.7e-4 / 1.2e-3, max 3.8e-3 / 5.9e-3 (paper /
    # far_relax); new median 5.6e-6 / 4.6e-6, p90 6.0e-4 / 6.2e-4, max 3.2e-3 / 5.0e-3
    for stat in (np.median, lambda v: np.percentile(v, 90), np.max):
        assert float(stat(err["new"])) <= float(stat(err["old"]))


def test_auxiliary_terms_are_the_lyapunov_functions():
    rng = np.random.default_rng(7)
    gains = LbscGains(1.3, 0.7)
    S = -np.diag([2.0, 2.5, 3.0, 5.0]) + 0.1 * rng.normal(size=(4, 4))
    model = QuadModel(S=S, F=np.diag([2.0, 2.2, 3.0, 4.0]) + 0.05 * rng.normal(size=(4, 4)))
    law = LawConstants.of(model, gains)
    for _ in range(200):
        x = rng.normal(size=8) * [3, 3, 3, 4, 2, 2, 2, 2]
        ref = RefSample(0.0, rng.normal(size=4) * 3, rng.normal(size=4), rng.normal(size=4))
        h, g, V = auxiliary_terms(x, ref.eta, ref.eta_dot, ref.eta_ddot, law)
        h_ref = auxiliary_law(x, ref, model, gains)
        g_ref = constraint_gradient(x, ref, model, gains)
        np.testing.assert_allclose(h, h_ref, rtol=1e-12, atol=1e-12 * np.max(np.abs(h_ref)))
        np.testing.assert_allclose(g, g_ref, rtol=1e-12, atol=1e-12 * np.max(np.abs(g_ref)))
        assert lyapunov_value(x, ref, gains) == pytest.approx(V, rel=1e-13)


def test_wind_compensated_law_cancels_the_disturbance():
    """F h_w + S v_b - S R' w4 = F h + S v_b: the disturbed closed loop sees the designed rate."""
    rng = np.random.default_rng(3)
    model, gains = QuadModel(), LbscGains()
    law = LawConstants.of(model, gains)
    for _ in range(50):
        x = rng.normal(size=8)
        ref = RefSample(0.0, rng.normal(size=4), rng.normal(size=4), rng.normal(size=4))
        wind = rng.normal(size=3) * 2
        h, g, V = auxiliary_terms(x, ref.eta, ref.eta_dot, ref.eta_ddot, law)
        hw, gw, Vw = auxiliary_terms(x, ref.eta, ref.eta_dot, ref.eta_ddot, law, wind)
        c, s = np.cos(x[3]), np.sin(x[3])
        R = np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
        w4 = np.r_[wind, 0.0]
        v = x[4:8]
        lhs = model.F @ hw + model.S @ (v - R.T @ w4)
        np.testing.assert_allclose(lhs, model.F @ h + model.S @ v, atol=1e-12)
        np.testing.assert_allclose(g, gw, rtol=0, atol=0)
        assert Vw == V


class _WindAware:
    """Passes the true constant wind to the controller (what an estimator would supply)."""

    def __init__(self, inner: NmpcController, wind: np.ndarray | None) -> None:
        self.inner, self.model, self.wind = inner, inner.model, wind

    def step(self, x, t, reference):  # noqa: ANN001, ANN201
        return self.inner.step(x, t, reference, wind_enu=self.wind)


@pytest.mark.parametrize("solver", ["fast", "ipopt"])
def test_hover_in_constant_wind_has_no_steady_state_error_with_known_wind(solver):
    model = QuadModel()
    ref = Trajectory(Hover((0.0, 0.0, 1.5)), YawFixed(0.3))
    wind = np.array([0.6, -0.4, 0.2])
    x0 = np.r_[ref.sample(0.0).eta, np.zeros(4)]
    errs = {}
    for label, known in (("known", wind), ("unknown", None)):
        ctrl = NmpcController(model, NmpcConfig(N=20, solver=solver))
        res = simulate(_WindAware(ctrl, known), ref, None, x0, 8.0, 0.05, wind=wind,
                       substeps=10)
        assert res.fallbacks == 0 and res.u_max_violations == 0
        errs[label] = float(np.max(res.pos_err[-40:]))  # the last 2 s
    # the vehicle is blown off the hover point unless the model knows the wind: the
    # disturbance 2|w| m/s^2 against a tracking cost with finite weights leaves an offset
    assert errs["unknown"] > 0.05
    assert errs["known"] < 1e-3, errs


def test_zero_wind_is_the_calm_problem(scene, recorded):
    model, ref, ob = scene
    cfg = NmpcConfig(N=20, solver="fast", hpipm_mu0=0.0, **RUNS["paper"])
    a, b = NmpcController(model, cfg, (ob,)), NmpcController(model, cfg, (ob,))
    for x, t in zip(recorded["paper_x"][:60], recorded["paper_t"][:60], strict=True):
        ra = a.step(x, t, ref)
        rb = b.step(x, t, ref, wind_enu=[0.0, 0.0, 0.0])
        np.testing.assert_array_equal(ra.u, rb.u)


def test_step_rejects_bad_batch_and_wind(scene):
    model, ref, ob = scene
    ctrl = NmpcController(model, NmpcConfig(N=10, solver="fast"), (ob,))
    x = np.r_[ref.sample(0.0).eta, np.zeros(4)]
    with pytest.raises(ValueError, match="N \\+ 1 = 11"):
        ctrl.step(x, 0.0, ref, ref_batch=ref.sample_many(0.05 * np.arange(20)))
    with pytest.raises(ValueError, match="not t \\+ delta"):
        ctrl.step(x, 0.0, ref, ref_batch=ref.sample_many(0.1 + 0.05 * np.arange(11)))
    with pytest.raises(ValueError, match="wind_enu"):
        ctrl.step(x, 0.0, ref, wind_enu=[1.0, float("nan"), 0.0])
    with pytest.raises(ValueError, match="wind_enu"):
        ctrl.step(x, 0.0, ref, wind_enu=[1.0, 0.0])


def test_lbsc_does_not_import_the_nmpc():
    import subprocess
    import sys

    code = ("import sys, controller.lbsc; "
            "print('controller.nmpc' in sys.modules, 'controller.solvers' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, cwd=Path(__file__).resolve().parents[2])
    assert out.stdout.split() == ["False", "False"], out.stderr
    assert LbscController  # the import above is the module under test


def test_lbsc_takes_the_same_optional_parameters():
    model = QuadModel()
    ref = Trajectory(Hover((0.0, 0.0, 1.5)), YawFixed(0.3))
    ctrl = LbscController(model)
    x = np.r_[0.3, -0.2, 1.2, 0.1, 0.2, 0.0, 0.1, 0.0]
    plain = ctrl.step(x, 0.0, ref)
    batched = ctrl.step(x, 0.0, ref, ref_batch=ref.sample_many(0.05 * np.arange(21)))
    np.testing.assert_array_equal(plain.u, batched.u)
    wind = np.array([0.6, -0.4, 0.2])
    windy = ctrl.step(x, 0.0, ref, wind_enu=wind)
    law = LawConstants.of(model, LbscGains())
    r0 = ref.sample(0.0)
    hw, _, _ = auxiliary_terms(x, r0.eta, r0.eta_dot, r0.eta_ddot, law, wind)
    np.testing.assert_allclose(windy.h, hw, rtol=0, atol=0)
    # the hover holds against the wind it is told about (the law alone, no optimiser)
    res = simulate(_LbscWind(ctrl, wind), ref, None, np.r_[r0.eta, np.zeros(4)], 10.0, 0.05,
                   wind=wind, substeps=10)
    assert float(np.max(res.pos_err[-40:])) < 1e-3


class _LbscWind:
    def __init__(self, inner: LbscController, wind: np.ndarray) -> None:
        self.inner, self.model, self.wind = inner, inner.model, wind

    def step(self, x, t, reference):  # noqa: ANN001, ANN201
        return self.inner.step(x, t, reference, wind_enu=self.wind)
