"""Yaw modes: how the yaw reference psi(t) (rad, CCW from +x/east, unwrapped) follows from a
path. A :class:`YawMode` is bound to one path (``bind``) and then evaluates psi, psi', psi''
from the path's samples."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence

import numpy as np

from controller.trajectories.base import Path, PathSample
from controller.trajectories.checks import finite, positive, vector
from controller.trajectories.heading import AngleTrack


class BoundYaw(ABC):
    """A yaw mode bound to one path."""

    @abstractmethod
    def evaluate(self, sample: PathSample) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """psi (rad, unwrapped), psi' (rad/s), psi'' (rad/s^2), each (n,)."""


class YawMode(ABC):
    """How the yaw reference follows from the position path."""

    @abstractmethod
    def bind(self, path: Path) -> BoundYaw:
        """Precompute what this mode needs for ``path`` (does not modify ``self``)."""


class BoundFixed(BoundYaw):
    def __init__(self, yaw: float) -> None:
        self.yaw = yaw

    def evaluate(self, sample: PathSample) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = sample.t.shape[0]
        return np.full(n, self.yaw), np.zeros(n), np.zeros(n)


class YawFixed(YawMode):
    """Constant yaw ``yaw`` (rad, CCW from +x/east), psi' = psi'' = 0."""

    def __init__(self, yaw: float) -> None:
        self.yaw = finite("yaw fixed", "yaw", yaw, "rad")

    def bind(self, path: Path) -> BoundYaw:
        return BoundFixed(self.yaw)


class BoundAnalytic(BoundYaw):
    def __init__(self, path: Path) -> None:
        self.path = path

    def evaluate(self, sample: PathSample) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        out = self.path.tangent_heading(sample.t)
        assert out is not None
        return out[0], out[1], out[2]


class _BoundTrack(BoundYaw):
    def __init__(self, track: AngleTrack, qsel: Callable[[PathSample], tuple[np.ndarray, ...]]):
        self.track = track
        self.qsel = qsel

    def evaluate(self, sample: PathSample) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        q, q1, q2 = self.qsel(sample)
        return self.track.evaluate(sample.t, q, q1, q2)


def _track_length(path: Path) -> tuple[float, bool]:
    if path.period is not None:
        return float(path.period), True
    if path.duration is not None:
        return float(path.duration), False
    return 1.0, False  # constant path (Hover): any window


def _make_track(
    path: Path,
    qsel: Callable[[PathSample], tuple[np.ndarray, ...]],
    eps_abs: float,
    eps_rel: float,
    fallback: float,
    what: str,
) -> _BoundTrack:
    length, periodic = _track_length(path)

    def q_fn(ts: np.ndarray, derivs: bool = False):  # noqa: ANN202
        sel = qsel(path.evaluate(ts))
        return sel if derivs else sel[0]

    track = AngleTrack(q_fn, length, periodic, eps_abs, eps_rel, fallback, what)
    return _BoundTrack(track, qsel)


class YawTangent(YawMode):
    """Yaw along the horizontal velocity: psi = atan2(y', x'), unwrapped, with exact psi', psi''.

    Where the horizontal speed is below ``min_speed`` (m/s) the heading is bridged smoothly
    (see :mod:`controller.trajectories.heading`): held at rest at the start/end of a finite
    path (joining the heading the path will take / last took) and turned the short way through
    an interior stop.
    Raise ``min_speed`` to also bridge slow near-vertical legs, where the tangent of a small
    horizontal velocity can swing fast. ``fallback`` (rad, 0 if None) is used
    only if the path never reaches ``min_speed`` horizontally (Hover, vertical Line).
    """

    def __init__(self, fallback: float | None = None, min_speed: float = 0.05) -> None:
        self.fallback = (
            None if fallback is None else finite("yaw tangent", "fallback", fallback, "rad")
        )
        self.min_speed = positive("yaw tangent", "min_speed", min_speed, "m/s")

    def bind(self, path: Path) -> BoundYaw:
        if path.tangent_heading(np.zeros(1)) is not None:
            return BoundAnalytic(path)
        return _make_track(
            path,
            lambda s: (s.v[:, :2], s.a[:, :2], s.j[:, :2]),
            self.min_speed,
            None,
            0.0 if self.fallback is None else self.fallback,
            "yaw tangent",
        )


class YawLookAt(YawMode):
    """Yaw pointing at ``point`` (ENU m, 2- or 3-vector; z ignored): psi = atan2(point - p).

    Unwrapped, exact psi', psi''. Within ``min_distance`` (m) of the point horizontally the
    heading is bridged smoothly (:mod:`controller.trajectories.heading`); ``fallback`` (rad,
    0 if None) is used only if the path always sits on the point.
    """

    def __init__(
        self, point: Sequence[float], min_distance: float = 0.1, fallback: float | None = None
    ) -> None:
        self.point = vector("yaw look_at", "point", point, sizes=(2, 3))[:2]
        self.min_distance = positive("yaw look_at", "min_distance", min_distance, "m")
        self.fallback = (
            None if fallback is None else finite("yaw look_at", "fallback", fallback, "rad")
        )

    def bind(self, path: Path) -> BoundYaw:
        pt = self.point
        return _make_track(
            path,
            lambda s: (pt[None, :] - s.p[:, :2], -s.v[:, :2], -s.a[:, :2]),
            self.min_distance,
            1.0,
            0.0 if self.fallback is None else self.fallback,
            "yaw look_at",
        )
