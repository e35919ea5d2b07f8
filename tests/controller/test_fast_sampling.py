"""The one-pass reference sampling of circles and helices (``Circle.reference_rows``).

It must give exactly the numbers of the general path evaluation + yaw binding (the fast path's
per-step sampling may not change a single input), and those are the true derivatives.
"""

from __future__ import annotations

import numpy as np
import pytest

from controller.trajectories import Circle, Helix, Hover, Trajectory, YawFixed, YawTangent

PATHS = [
    Circle((1.0, 2.0, 3.0), 2.0, 20.0, 0.3),
    Circle((-1.0, 0.5, 1.0), 0.7, 7.0, -1.0, clockwise=True),
    Helix((0.0, 0.0, 1.0), 1.5, 9.0, 0.2, 0.4),
]


@pytest.mark.parametrize("path", PATHS, ids=["ccw", "cw", "helix"])
@pytest.mark.parametrize("yaw", [YawTangent(), YawFixed(0.7)], ids=["tangent", "fixed"])
def test_one_pass_rows_equal_the_general_evaluation(path, yaw):
    ts = np.linspace(-3.0, 50.0, 2001)
    tr = Trajectory(path, yaw)
    assert tr._one_pass
    fast = tr.sample_many(ts)
    s = path.evaluate(ts)
    psi, dpsi, ddpsi = yaw.bind(path).evaluate(s)
    np.testing.assert_array_equal(fast.t, ts)
    np.testing.assert_array_equal(fast.eta, np.column_stack([s.p, psi]))
    np.testing.assert_array_equal(fast.eta_dot, np.column_stack([s.v, dpsi]))
    np.testing.assert_array_equal(fast.eta_ddot, np.column_stack([s.a, ddpsi]))
    # and they are derivatives of each other (central differences, O(h^2))
    h = 1e-5
    for t in (0.0, 1.3, 17.9):
        a, b = tr.sample(t - h), tr.sample(t + h)
        np.testing.assert_allclose((b.eta - a.eta) / (2 * h), tr.sample(t).eta_dot, atol=1e-6)
        np.testing.assert_allclose((b.eta_dot - a.eta_dot) / (2 * h), tr.sample(t).eta_ddot,
                                   atol=1e-6)


def test_other_references_take_the_general_path():
    assert not Trajectory(Hover((0.0, 0.0, 1.0)), YawFixed(0.0))._one_pass
