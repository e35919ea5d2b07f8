"""The separation guard of a fallback command against its geometric contract: what it returns
is the Euclidean projection of the command onto the cone of non-closing velocities (checked by
the projection's variational inequality against sampled members of the cone), and it is the
identity where no neighbour is near."""

from __future__ import annotations

import numpy as np
import pytest

from controller import frames
from controller.lyapunov import LbscGains, auxiliary_law, saturate
from controller.model import QuadModel, rk4_step
from controller.separation_guard import (
    guard_radii,
    guard_velocity,
    scale_to_box,
    slowest_time_constant,
)
from controller.trajectories import Line, Trajectory, YawFixed

RNG = np.random.default_rng(7)


def _near_normals(p: np.ndarray, q: np.ndarray, radius: float) -> np.ndarray:
    rel = q - p
    d = np.linalg.norm(rel, axis=1)
    return rel[d < radius] / d[d < radius, None]


def test_far_or_unknown_neighbours_leave_the_command_as_it_is() -> None:
    v = np.array([1.0, -0.5, 0.2])
    q = np.array([[3.0, 0.0, 0.0], [np.nan, np.nan, np.nan]])
    w, n = guard_velocity(v, np.zeros(3), q, radius=1.5)
    assert n == 0
    np.testing.assert_array_equal(w, v)


def test_a_head_on_neighbour_takes_the_closing_component_only() -> None:
    v = np.array([1.0, 0.4, -0.1])  # towards +x, the neighbour 1 m ahead
    w, n = guard_velocity(v, np.zeros(3), np.array([[1.0, 0.0, 0.0]]), radius=1.5)
    assert n == 1
    np.testing.assert_allclose(w, [0.0, 0.4, -0.1], atol=1e-12)
    # moving away already: nothing to take
    w, _ = guard_velocity(-v, np.zeros(3), np.array([[1.0, 0.0, 0.0]]), radius=1.5)
    np.testing.assert_array_equal(w, -v)


@pytest.mark.parametrize("trial", range(40))
def test_the_guarded_command_is_the_projection_onto_the_non_closing_cone(trial: int) -> None:
    p = RNG.normal(size=3)
    q = p + RNG.normal(size=(RNG.integers(1, 6), 3))
    v = RNG.normal(size=3) * 2.0
    radius = 2.0
    w, n = guard_velocity(v, p, q, radius)
    normals = _near_normals(p, q, radius)
    assert n == len(normals)
    if n == 0:
        np.testing.assert_array_equal(w, v)
        return
    assert np.all(normals @ w <= 1e-8)  # never closes on a near neighbour
    assert np.linalg.norm(w) <= np.linalg.norm(v) + 1e-9  # a projection onto a cone through 0
    # variational inequality of the projection: (v - w) . (z - w) <= 0 for every z in the cone
    z = RNG.normal(size=(4000, 3)) * 3.0
    z = z[np.all(z @ normals.T <= 0.0, axis=1)]
    if not np.allclose(w, 0.0):
        assert len(z) > 0
    assert np.all((z - w) @ (v - w) <= 1e-6 * (1.0 + np.linalg.norm(z, axis=1)))


def test_two_guarded_vehicles_never_command_a_closing_relative_velocity() -> None:
    for _ in range(200):
        pa, pb = RNG.normal(size=3), RNG.normal(size=3)
        va, _ = guard_velocity(RNG.normal(size=3), pa, pb[None], radius=10.0)
        vb, _ = guard_velocity(RNG.normal(size=3), pb, pa[None], radius=10.0)
        # d/dt |pb - pa|^2 / 2 = (pb - pa) . (vb - va) >= 0
        assert (pb - pa) @ (vb - va) >= -1e-9


def test_boxed_in_the_vehicle_stops_and_a_coincident_neighbour_stops_it() -> None:
    six = np.vstack([np.eye(3), -np.eye(3)])  # neighbours on every side
    w, n = guard_velocity(np.array([0.7, -0.3, 0.5]), np.zeros(3), six, radius=1.5)
    assert n == 6
    np.testing.assert_allclose(w, 0.0, atol=1e-12)
    w, _ = guard_velocity(np.array([0.7, -0.3, 0.5]), np.ones(3), np.ones((1, 3)), radius=1.5)
    np.testing.assert_array_equal(w, 0.0)


def test_cylindrical_neighbours_leave_the_vertical_velocity() -> None:
    # distances are horizontal: a neighbour 3 m up but 2 m east is not near; one 1 m east and
    # 2 m up is; one straight above gives no horizontal direction: the horizontal command stops
    v = np.array([1.0, 0.0, 0.8])
    w, n = guard_velocity(v, np.zeros(3), np.array([[2.0, 0.0, 3.0]]), 1.5, horizontal=True)
    assert n == 0
    w, n = guard_velocity(v, np.zeros(3), np.array([[0.0, 0.0, 1.0]]), 1.5, horizontal=True)
    assert n == 1
    np.testing.assert_array_equal(w, [0.0, 0.0, 0.8])
    w, n = guard_velocity(v, np.zeros(3), np.array([[1.0, 0.0, 2.0]]), 1.5, horizontal=True)
    assert n == 1
    np.testing.assert_allclose(w, [0.0, 0.0, 0.8], atol=1e-12)
    # a sphere would have counted that one as 2.24 m away: not near
    w, n = guard_velocity(v, np.zeros(3), np.array([[1.0, 0.0, 2.0]]), 1.5)
    assert n == 0


def test_scaling_into_the_box_keeps_the_direction() -> None:
    u = np.array([1.5, -0.5, 0.25])
    got = scale_to_box(u, np.array([1.0, 1.0, 1.0]))
    np.testing.assert_allclose(got, u / 1.5)
    assert np.all(np.abs(got) <= 1.0 + 1e-12)
    np.testing.assert_array_equal(scale_to_box(u, np.full(3, 2.0)), u)


def test_the_guard_radius_is_the_limit_plus_what_the_pair_still_closes() -> None:
    p, q = np.zeros(3), np.array([[2.0, 0.0, 0.0], [0.0, 3.0, 0.0]])
    v = np.array([0.8, 0.0, 0.0])  # closing on the first at 0.8, passing the second
    vq = np.array([[-0.5, 0.3, 0.0], [np.nan, np.nan, np.nan]])  # the first closes at 0.5
    radii = guard_radii(p, v, q, vq, min_separation=1.0, stop_time_s=0.6, margin_m=0.05)
    np.testing.assert_allclose(radii, [1.0 + 0.05 + 0.6 * (0.8 + 0.5), 1.05])
    # receding speeds do not shrink it below the limit + margin
    radii = guard_radii(p, -v, q, -vq, min_separation=1.0, stop_time_s=0.6, margin_m=0.05)
    np.testing.assert_allclose(radii, [1.05, 1.05])


def test_the_slowest_time_constant_is_read_from_the_translational_block() -> None:
    assert slowest_time_constant(QuadModel().S) == pytest.approx(0.5)  # tau (0.5, 0.5, 1/3)
    s = -np.diag([2.0, 4.0, 3.0, 0.1])  # the yaw loop (slowest here) is not translational
    assert slowest_time_constant(s) == pytest.approx(0.5)
    with pytest.raises(ValueError, match="do not decay"):
        slowest_time_constant(np.diag([-1.0, 0.5, -1.0, -1.0]))


def _fly_fallbacks(n: int, guarded: bool, min_sep: float = 1.0) -> float:
    """``n`` vehicles on a 3 m circle fly saturate(h(x)) - the certified fallback, which sees
    no neighbour - to the opposite point through the centre, every step, with or without the
    guard; the model's own first-order velocity loops; returns the closest approach (m)."""
    model, gains, dt = QuadModel(), LbscGains(), 0.05
    ang = 2.0 * np.pi * np.arange(n) / n + 0.1  # not symmetric: the centre is not a saddle
    starts = np.stack([3.0 * np.cos(ang), 3.0 * np.sin(ang), np.full(n, 1.5)], axis=1)
    refs = [
        Trajectory(Line(list(s), list(-s * [1, 1, -1] + [0, 0, 3.0]), max_speed=0.8),
                   YawFixed(0.0))
        for s in starts
    ]
    xs = [np.r_[s, 0.0, np.zeros(4)] for s in starts]
    stop = slowest_time_constant(model.S) + 2.0 * dt
    closest = np.inf
    for k in range(int(12.0 / dt)):
        t = k * dt
        pos = np.array([x[0:3] for x in xs])
        vel = np.array([frames.body_to_world_enu(x[4:7], x[3]) for x in xs])
        us = []
        for i, x in enumerate(xs):
            u = saturate(auxiliary_law(x, refs[i].sample(t), model, gains), model.u_max)
            if guarded:
                others = [j for j in range(n) if j != i]
                radii = guard_radii(pos[i], vel[i], pos[others], vel[others], min_sep, stop)
                v_w, _ = guard_velocity(frames.body_to_world_enu(u[0:3], x[3]), pos[i],
                                        pos[others], np.maximum(radii, 1.5))
                u = np.r_[scale_to_box(frames.world_to_body_enu(v_w, x[3]), model.u_max[:3]),
                          u[3]]
            us.append(u)
        xs = [rk4_step(x, u, dt, model, substeps=4) for x, u in zip(xs, us, strict=True)]
        pos = np.array([x[0:3] for x in xs])
        for i in range(n):
            for j in range(i + 1, n):
                closest = min(closest, float(np.linalg.norm(pos[i] - pos[j])))
    return closest


@pytest.mark.parametrize("n", [2, 4])
def test_vehicles_on_nothing_but_their_fallback_keep_the_limit_when_guarded(n: int) -> None:
    assert _fly_fallbacks(n, guarded=False) < 0.3  # the references collide at the centre
    assert _fly_fallbacks(n, guarded=True) >= 1.0
