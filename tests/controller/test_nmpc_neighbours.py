"""Moving obstacles ("neighbours") in the NMPC: per-stage sphere slots in P(x).

Checked against geometry and against the problem without the slots: with no neighbour the
solution is the one of a controller built without neighbour slots (both back-ends); a
neighbour that will cross the vehicle's path is avoided where it *will* be at each stage, not
where it is now; the fast path's closed loop keeps a moving sphere's distance where the plain
controller runs into it.
"""

from __future__ import annotations

import numpy as np
import pytest

from controller.model import QuadModel, rk4_step
from controller.nmpc import NmpcConfig, NmpcController
from controller.obstacles import Obstacle
from controller.ocp import OBSTACLE_SLOT, Ocp, make_spec, neighbour_slots
from controller.trajectories import Line, Trajectory, YawFixed

DELTA, N = 0.05, 20
RS = 1.2  # neighbour safety radius, m


@pytest.fixture(scope="module")
def model() -> QuadModel:
    return QuadModel()


@pytest.fixture(scope="module")
def reference() -> Trajectory:
    # east along y = 0 at 1.5 m, 8 m in 12 s
    return Trajectory(Line((-4.0, 0.0, 1.5), (4.0, 0.0, 1.5), duration=12.0), YawFixed(0.0))


def _controllers(model, solver: str, n_nbr: int):
    obs = [Obstacle((0.0, 3.0, 1.5), 0.3, 0.8, name="post")]
    base = NmpcController(model, NmpcConfig(solver=solver), obs)
    with_slots = NmpcController(model, NmpcConfig(solver=solver, max_neighbours=n_nbr), obs)
    return base, with_slots


def test_neighbour_block_layout_is_stage_major() -> None:
    pos = np.zeros((2, 3, 3))
    pos[0, :, 0] = [1.0, 2.0, 3.0]
    pos[1, :, 1] = [7.0, 8.0, 9.0]
    pos[1, 1] = np.nan  # unknown at stage 1
    blk = neighbour_slots(pos, 3, 3, 1.5, 50.0).reshape(3, 3, OBSTACLE_SLOT)
    assert blk[2, 0].tolist() == [3.0, 0.0, 0.0, 1.5, 50.0, 1.0]
    assert blk[0, 1].tolist() == [0.0, 7.0, 0.0, 1.5, 50.0, 1.0]
    assert blk[1, 1, 4] == 0.0  # inactive where unknown
    assert np.all(blk[:, 2, 4] == 0.0) and np.all(blk[:, 2, 2] < -100)  # unused slot
    with pytest.raises(ValueError, match="max_neighbours=1"):
        neighbour_slots(pos, 1, 3, 1.5, 50.0)


def test_cost_sees_each_stages_neighbour(model) -> None:
    """J(w, p) with one neighbour = J without + delta * the sigmoid at each stage's state
    against that stage's centre (numpy formula of controller.obstacles)."""
    from controller.obstacles import obstacle_cost

    kw = dict(N=5, delta=DELTA, Q=(1.0,) * 8, R=(0.1,) * 4, Q_terminal=(1.0,) * 8,
              rk4_substeps=1, max_obstacles=1, obstacle_k=5.0, stability_constraint=False,
              obstacle_cost=True)
    ocp = Ocp(make_spec(model, max_neighbours=1, **kw))
    rng = np.random.default_rng(3)
    w = rng.normal(size=ocp.spec.nw)
    x = rng.normal(size=8)
    xr = rng.normal(size=(6, 8))
    from controller.ocp import obstacle_slots

    ob = obstacle_slots([], 1, 50.0)
    centres = rng.normal(size=(1, 5, 3)) * 0.5
    p0 = ocp.pack_params(x, xr, ob, np.zeros(4), 0.0)
    p1 = ocp.pack_params(
        x, xr, ob, np.zeros(4), 0.0, neighbour_block=neighbour_slots(centres, 1, 5, RS, 50.0)
    )
    J = ocp.cost_function()
    Jm = ocp.mapped_cost_function()
    states = np.vstack([x, ocp.spec.split(w)[0]])  # x_0..x_N
    expect = sum(
        DELTA * obstacle_cost(states[k, :3], [Obstacle(tuple(centres[0, k]), RS, RS)], 50.0, 5.0)
        for k in range(5)
    )
    for fn in (J, Jm):
        assert float(fn(w, p1)) - float(fn(w, p0)) == pytest.approx(expect, rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("solver", ["fast", "ipopt"])
def test_without_neighbours_the_result_is_unchanged(model, reference, solver) -> None:
    base, slots = _controllers(model, solver, 3)
    x_a = np.array([-4.2, 0.3, 1.3, 0.1, 0.0, 0.0, 0.0, 0.0])
    x_b = x_a.copy()
    for k in range(30):
        t = k * DELTA
        ra, rb = base.step(x_a, t, reference), slots.step(x_b, t, reference)
        np.testing.assert_allclose(rb.u, ra.u, atol=1e-7, rtol=0)
        np.testing.assert_allclose(rb.predicted_states, ra.predicted_states, atol=1e-6, rtol=0)
        assert rb.constraint == ra.constraint and rb.fallback == ra.fallback
        x_a = rk4_step(x_a, ra.u, DELTA, model)
        x_b = rk4_step(x_b, rb.u, DELTA, model)


def _crossing_neighbour(ts: np.ndarray) -> np.ndarray:
    """A neighbour flying north at 1 m/s along x = 0.1 m, crossing y = 0 at t = 0.9 s."""
    return np.stack([np.full_like(ts, 0.1), ts - 0.9, np.full_like(ts, 1.5)], axis=1)[None]


def test_prediction_avoids_where_the_neighbour_will_be(model) -> None:
    """Hover reference at the origin; a neighbour (r_s 0.6 m) now 0.9 m south passes 0.1 m
    from the origin at t = 0.9 s (stage 18). The converged prediction keeps > 0.5 m from where
    the neighbour is at each stage; without it the vehicle stays put (0.1 m), and a static
    sphere at the neighbour's present position does not do it either (< 0.2 m)."""
    from controller.trajectories import Hover

    rs = 0.6
    ref = Trajectory(Hover((0.0, 0.0, 1.5)), YawFixed(0.0))
    x0 = np.array([0.0, 0.0, 1.5, 0.0, 0.0, 0.0, 0.0, 0.0])
    src = _crossing_neighbour(DELTA * np.arange(N))

    def closest(rec) -> float:
        return float(np.min(np.linalg.norm(rec.predicted_states[:N, :3] - src[0], axis=1)))

    ctl = NmpcController(model, NmpcConfig(solver="ipopt", max_neighbours=1))
    ctl.set_neighbours(_crossing_neighbour, rs)
    rec = ctl.step(x0, 0.0, ref)
    assert not rec.fallback and rec.constraint == "released"  # (1d) released near it
    np.testing.assert_allclose(ctl.neighbour_positions, src)  # asked at the stage times
    assert closest(rec) > 0.5
    plain = NmpcController(model, NmpcConfig(solver="ipopt")).step(x0, 0.0, ref)
    assert closest(plain) < 0.15
    static = NmpcController(
        model, NmpcConfig(solver="ipopt"), [Obstacle(tuple(src[0, 0]), 0.1, rs)]
    ).step(x0, 0.0, ref)
    assert closest(static) < 0.2


def test_fast_closed_loop_keeps_a_moving_sphere_away(model, reference) -> None:
    """The line reference runs east through a neighbour flying west 0.3 m north of it (its
    centre passes the reference at t = 6 s). Closed loop on the model: with the neighbour
    in the cost the vehicle keeps > 1 m from it, without it passes within 0.4 m."""

    def neighbour(ts: np.ndarray) -> np.ndarray:
        return np.stack([-(ts - 6.0) * (8.0 / 12.0), np.full_like(ts, 0.3),
                         np.full_like(ts, 1.5)], axis=1)[None]

    def fly(avoid: bool) -> float:
        ctl = NmpcController(model, NmpcConfig(solver="fast", max_neighbours=2))
        if avoid:
            ctl.set_neighbours(neighbour, RS)
        x = np.array([-4.0, 0.0, 1.5, 0.0, 0.0, 0.0, 0.0, 0.0])
        dmin = np.inf
        for k in range(int(12.0 / DELTA)):
            t = k * DELTA
            rec = ctl.step(x, t, reference)
            x = rk4_step(x, rec.u, DELTA, model)
            dmin = min(dmin, float(np.linalg.norm(x[:3] - neighbour(np.array([t + DELTA]))[0, 0])))
        return dmin

    assert fly(avoid=False) < 0.4
    assert fly(avoid=True) > 1.0


def test_set_neighbours_validates(model) -> None:
    ctl = NmpcController(model, NmpcConfig(solver="ipopt"))
    with pytest.raises(ValueError, match="max_neighbours=0"):
        ctl.set_neighbours(np.zeros((1, N, 3)), 1.0)
    ctl2 = NmpcController(model, NmpcConfig(solver="ipopt", max_neighbours=1))
    with pytest.raises(ValueError, match="radius"):
        ctl2.set_neighbours(np.zeros((1, N, 3)), 0.0)
