"""The paper's scenario is defined once (study.scenario) and matches the anchors' problem
statement: a 2 m circle at 1.5 m altitude, period 20 s, tangent yaw, the obstacle at
(2, 0, 1.5) on the path, a start 0.87 m off the reference; bench and reproduce fly it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from study import bench, reproduce, scenario


def test_reference_is_the_paper_circle():
    ref = scenario.paper_reference()
    t = np.linspace(0.0, 20.0, 81)
    p = ref.sample_many(t).eta[:, 0:3]
    assert np.allclose(np.hypot(p[:, 0], p[:, 1]), 2.0, atol=1e-9)
    assert np.allclose(p[:, 2], 1.5, atol=1e-12)
    assert np.allclose(p[0], p[-1], atol=1e-9)  # period 20 s
    assert np.allclose(p[0], (2.0, 0.0, 1.5), atol=1e-12)  # phase 0
    assert np.allclose(ref.sample(5.0).eta[0:3], (0.0, 2.0, 1.5), atol=1e-9)  # CCW
    # tangent yaw: heading along the velocity, which a central difference gives
    for tk in (1.0, 7.3, 13.0):
        d = ref.sample(tk + 1e-4).eta[0:2] - ref.sample(tk - 1e-4).eta[0:2]
        psi = ref.sample(tk).eta[3]
        err = math.atan2(math.sin(psi - math.atan2(d[1], d[0])),
                         math.cos(psi - math.atan2(d[1], d[0])))
        assert abs(err) < 1e-6


def test_obstacle_on_the_path_and_start_offset():
    ob = scenario.paper_obstacle()
    assert tuple(ob.center) == (2.0, 0.0, 1.5)
    assert math.hypot(ob.center[0], ob.center[1]) == pytest.approx(2.0)  # on the circle
    ref = scenario.paper_reference()
    x0 = scenario.start_state(ref)
    off = np.linalg.norm(x0[0:3] - ref.sample(0.0).eta[0:3])
    assert off == pytest.approx(math.sqrt(0.75), abs=1e-12)  # 0.87 m
    assert x0[3] == pytest.approx(ref.sample(0.0).eta[3])
    assert np.all(x0[4:] == 0.0)
    # the paper's model: S = diag(-2,-2,-3,-5), F = diag(2,2,3,5), |u_i| <= 1
    m = scenario.paper_model()
    assert np.allclose(np.diag(m.S), (-2, -2, -3, -5)) and np.allclose(np.diag(m.F), (2, 2, 3, 5))
    assert np.allclose(m.u_max, 1.0)


def test_bench_and_reproduce_fly_the_same_scenario():
    b = bench.Scenario.paper()
    obstacle_case = next(c for c in reproduce.build_cases() if c.name == "obstacle")
    assert np.array_equal(b.x0, obstacle_case.x0)
    t = np.linspace(0.0, 20.0, 41)
    assert np.array_equal(b.reference.sample_many(t).states(),
                          obstacle_case.reference.sample_many(t).states())
    assert [(tuple(o.center), o.radius, o.safety_radius) for o in b.obstacles] == [
        (tuple(o.center), o.radius, o.safety_radius) for o in obstacle_case.obstacles]
    assert b.delta == reproduce.PAPER_DELTA_S
    assert np.array_equal(b.model.S, reproduce.paper_model().S)
    assert np.array_equal(b.model.F, reproduce.paper_model().F)
