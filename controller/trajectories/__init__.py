"""Reference library for the NMPC: smooth position paths combined with a yaw mode.

Everything is in the paper frame: world ENU metres (x east, y north, z up), yaw in rad CCW
from +x, unwrapped (continuous over many laps). Times are seconds from the start of the
reference.

Design
------
* A :class:`Path` gives the position p(t) and its first three time derivatives (m, m/s, m/s^2,
  m/s^3, each ``(n, 3)``) at times ``ts``, analytically and vectorised over ``ts``.
* A :class:`YawMode` is bound to a path (``yaw.bind(path)``) and turns the path's derivatives
  into psi, psi', psi'' (rad, rad/s, rad/s^2, each ``(n,)``).
* :class:`Trajectory` (``Trajectory(path, yaw)``) combines both into a
  :class:`controller.reference.Reference`: eta = [p, psi], eta_dot = [p', psi'],
  eta_ddot = [p'', psi''].

Finite paths (:class:`Line`, :class:`Waypoints`) hold still at their start before t = 0 and at
their end after ``duration`` (all derivatives exactly zero there). Periodic paths
(:class:`Circle`, :class:`FigureEight`, :class:`Helix`) repeat forever (also for t < 0);
their ``duration`` is one lap. :class:`Hover` is constant with ``duration`` None.

Modules (this package re-exports their public names, so ``from controller.trajectories import
Circle`` is the way to use them):

* ``base``: the :class:`Path` protocol and :class:`PathSample`;
* ``closed_form``: :class:`Hover`, :class:`Line`, :class:`Circle`, :class:`Helix`,
  :class:`FigureEight`;
* ``waypoints``: :class:`Waypoints` (the spline through points and its timing);
* ``heading``: the unwrapped angle of a planar vector (how tangent and look-at yaw are computed,
  and how an undefined heading is bridged);
* ``yaw``: :class:`YawFixed`, :class:`YawTangent`, :class:`YawLookAt`;
* ``trajectory``: :class:`Trajectory` and the factory by kind name (``make_trajectory``,
  ``make_yaw``);
* ``checks``: the argument checks they share (ValueError naming the argument and its unit).
"""

from __future__ import annotations

from controller.trajectories.base import Path, PathSample
from controller.trajectories.closed_form import Circle, FigureEight, Helix, Hover, Line
from controller.trajectories.trajectory import (
    TRAJECTORY_KINDS,
    YAW_KINDS,
    Trajectory,
    make_trajectory,
    make_yaw,
)
from controller.trajectories.waypoints import Waypoints
from controller.trajectories.yaw import YawFixed, YawLookAt, YawMode, YawTangent

__all__ = [
    "PathSample",
    "Path",
    "Hover",
    "Line",
    "Circle",
    "FigureEight",
    "Helix",
    "Waypoints",
    "YawMode",
    "YawFixed",
    "YawTangent",
    "YawLookAt",
    "Trajectory",
    "TRAJECTORY_KINDS",
    "YAW_KINDS",
    "make_trajectory",
    "make_yaw",
]
