"""The size-specialised Riccati interior point QP solver (``qp_solver="riccati"``).

Checked against the exact solutions of the QPs of the recorded closed loops
(``data/fast_path_recorded.npz``, solved by HPIPM to 1e-11 in robust mode) alongside the HPIPM
call it can replace, against the physics of (1d) and the input box in closed loop, and for the
status codes the certified fallback relies on.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from controller.lyapunov import LbscGains, auxiliary_law, constraint_gradient
from controller.model import QuadModel
from controller.nmpc import NmpcConfig, NmpcController
from controller.obstacles import Obstacle
from controller.simulate import simulate
from controller.solvers import RtiBackend, RtiOptions
from controller.trajectories import Circle, Trajectory, YawTangent

DATA = Path(__file__).with_name("data") / "fast_path_recorded.npz"
RUNS = {
    "paper": {"constraint_near_obstacles": "enforce", "infeasible_constraint": "fallback"},
    "far_relax": {},
}


@pytest.fixture(scope="module")
def recorded() -> dict[str, np.ndarray]:
    return dict(np.load(DATA))


@pytest.fixture(scope="module")
def scene() -> tuple[QuadModel, Trajectory, Obstacle]:
    ref = Trajectory(Circle((0.0, 0.0, 1.5), 2.0, 20.0, phase=0.0), YawTangent())
    ob = Obstacle((2.0, 0.0, 1.5), radius=0.3, safety_radius=0.8, name="sphere")
    return QuadModel(), ref, ob


def _recorded_qps(ctrl: NmpcController, recorded, ref, name):  # noqa: ANN001, ANN202
    """The (w0, p) of every QP the default fast path solves replaying a recorded loop."""
    qps: list[tuple[np.ndarray, np.ndarray]] = []
    inner = ctrl.backend.solve

    def spy(w0, p):  # noqa: ANN001, ANN202
        qps.append((w0.copy(), p.copy()))
        return inner(w0, p)

    ctrl.backend.solve = spy
    for x, t in zip(recorded[f"{name}_x"], recorded[f"{name}_t"], strict=True):
        ctrl.step(x, t, ref)
    return qps


@pytest.mark.parametrize("name", list(RUNS))
def test_riccati_is_as_close_to_the_exact_qp_solutions_as_hpipm(recorded, scene, name):
    model, ref, ob = scene
    ctrl = NmpcController(model, NmpcConfig(N=20, solver="fast", qp_solver="hpipm",
                                            **RUNS[name]), (ob,))
    qps = _recorded_qps(ctrl, recorded, ref, name)
    solvers = {
        "exact": RtiOptions(hpipm_tol=(1e-11,) * 4, hpipm_iter_max=200, hpipm_mode="robust",
                            qp_solver="hpipm"),
        "hpipm": RtiOptions(qp_solver="hpipm"),
        "riccati": RtiOptions(qp_solver="riccati"),
    }
    w = {}
    for key, opts in solvers.items():
        backend = RtiBackend(ctrl.ocp, opts)
        assert backend.qp_name == ("riccati" if key == "riccati" else "hpipm")
        nat = backend.native
        assert nat is not None
        rows = []
        for w0, p in qps:
            nat.w[:] = w0
            nat.p[:] = p
            assert nat.step() == 0, key
            rows.append(nat.w.copy())
        w[key] = np.array(rows)
    u_max = float(np.max(model.u_max))
    # the new inputs stay in the box (to the interior point's slack) on every QP
    assert np.all(np.abs(w["riccati"][:, 0:4]) <= u_max + 1e-8)
    err = {k: np.max(np.abs(w[k][:, 0:4] - w["exact"][:, 0:4]), axis=1)
           for k in ("hpipm", "riccati")}
    # measured (paper / far_relax): hpipm median 5.6e-6 / 4.6e-6, p90 6.0e-4 / 6.2e-4,
    # max 3.23e-3 / 5.01e-3; riccati median 4.8e-6 / 3.9e-6, p90 4.8e-4 / 6.2e-4,
    # max 3.23e-3 / 4.76e-3. The maxima come from the same QPs for both solvers (both stop at
    # tol_comp = 1e-6 on a weakly active row: the exact distance there is set by where the
    # last iterate lands inside the tolerance), so the max is compared with 1 % room.
    assert float(np.median(err["riccati"])) <= float(np.median(err["hpipm"]))
    assert float(np.percentile(err["riccati"], 90)) <= float(np.percentile(err["hpipm"], 90))
    assert float(np.max(err["riccati"])) <= 1.01 * float(np.max(err["hpipm"]))
    # the whole predicted trajectory, not only u_0: typical distance no larger
    full = {k: np.median(np.max(np.abs(w[k] - w["exact"]), axis=1)) for k in ("hpipm", "riccati")}
    assert full["riccati"] <= full["hpipm"]


def test_riccati_status_codes_reach_the_fallback(recorded, scene):
    model, ref, ob = scene
    ctrl = NmpcController(model, NmpcConfig(N=20, solver="fast", **RUNS["paper"]), (ob,))
    w0, p = _recorded_qps(ctrl, recorded, ref, "paper")[5]
    one_iter = RtiBackend(ctrl.ocp, RtiOptions(qp_solver="riccati", hpipm_iter_max=1))
    res = one_iter.solve(w0, p)
    assert not res.success
    assert res.status == "riccati status 1 (max iterations)"
    assert res.iterations == 1
    backend = RtiBackend(ctrl.ocp, RtiOptions(qp_solver="riccati"))
    bad = p.copy()
    bad[ctrl.ocp.param_offsets()["x_ref"]] = np.nan
    res = backend.solve(w0, bad)
    assert not res.success
    assert res.status == "riccati status -1 (non-finite QP data)"
    ok = backend.solve(w0, p)
    assert ok.success and ok.status == "rti" and np.isfinite(ok.cost)
    # and the controller flies the certified fallback when the solver says no
    ctrl_fail = NmpcController(model, NmpcConfig(N=20, solver="fast", **RUNS["paper"]), (ob,))
    ctrl_fail.backend = one_iter
    x, t = recorded["paper_x"][5], recorded["paper_t"][5]
    rec = ctrl_fail.step(x, t, ref)
    assert rec.fallback and rec.fallback_reason.startswith("solver failed (riccati status 1")
    h = auxiliary_law(x, ref.sample(t), model, LbscGains())
    np.testing.assert_allclose(rec.u, np.clip(h, -model.u_max, model.u_max), rtol=0, atol=0)


@pytest.mark.parametrize("name", list(RUNS))
def test_riccati_closed_loop_honours_the_box_and_1d(scene, name):
    model, ref, ob = scene
    x0 = np.r_[ref.sample(0.0).eta + np.array([0.6, -0.5, 0.3, 0.4]), np.zeros(4)]
    gains = LbscGains()
    costs = {}
    for qp in ("hpipm", "riccati"):
        cfg = NmpcConfig(N=20, solver="fast", qp_solver=qp, **RUNS[name])
        ctrl = NmpcController(model, cfg, (ob,))
        res = simulate(ctrl, ref, None, x0, 4.0, cfg.delta, obstacles=(ob,), substeps=10)
        assert res.fallbacks == 0 and res.u_max_violations == 0 and not res.diverged
        assert np.all(np.abs(res.u) <= model.u_max)
        # (1d) against the physics of controller.lyapunov wherever the run enforced it
        for k in range(len(res.t)):
            r0 = ref.sample(float(res.t[k]))
            h = auxiliary_law(res.x[k], r0, model, gains)
            g = constraint_gradient(res.x[k], r0, model, gains)
            if name == "paper":  # (1d) enforced on every step that is not a fallback
                tol = cfg.margin_tol * max(1.0, abs(float(g @ h)),
                                           float(np.abs(g) @ model.u_max))
                assert float(g @ (res.u[k] - h)) >= -tol, k
        e = res.x - res.x_ref
        costs[qp] = float(np.sum(e[:, 0:3] ** 2) + np.sum(res.u**2))
    assert costs["riccati"] == pytest.approx(costs["hpipm"], rel=0.01)


def test_qp_solver_is_validated():
    with pytest.raises(ValueError, match="qp_solver must be one of"):
        NmpcConfig(qp_solver="daqp")
    with pytest.raises(ValueError, match="qp_solver must be one of"):
        RtiBackend(NmpcController(QuadModel(), NmpcConfig(N=5)).ocp, RtiOptions(qp_solver="x"))


def test_degenerate_1d_row_with_zero_gradient_is_solved(recorded, scene):
    """On the reference (z1 = z2 = 0) g = 0 and the row reads 0'u_0 >= 0: every u meets it
    with a zero slack; the full Newton step would zero that slack exactly (found hovering on the
    reference in wind: 160 NaN statuses), so the step must stop short of it like any other."""
    model, ref, ob = scene
    ctrl = NmpcController(model, NmpcConfig(N=20, solver="fast", **RUNS["paper"]), (ob,))
    w0, p = _recorded_qps(ctrl, recorded, ref, "paper")[50]
    off = ctrl.ocp.param_offsets()["g"]
    p = p.copy()
    p[off : off + 5] = 0.0
    u0 = {}
    for qp in ("hpipm", "riccati"):
        nat = RtiBackend(ctrl.ocp, RtiOptions(qp_solver=qp)).native
        assert nat is not None
        nat.w[:] = w0
        nat.p[:] = p
        assert nat.step() == 0, qp
        u0[qp] = nat.w[:4].copy()
    np.testing.assert_allclose(u0["riccati"], u0["hpipm"], atol=1e-2)
