"""A trajectory: a path combined with a yaw mode into a :class:`controller.reference.Reference`,
and the factory from kind names (``make_trajectory``, ``make_yaw``)."""

from __future__ import annotations

import inspect

import numpy as np

from controller.reference import RefBatch, Reference
from controller.trajectories.base import Path
from controller.trajectories.checks import as_times
from controller.trajectories.closed_form import Circle, FigureEight, Helix, Hover, Line
from controller.trajectories.waypoints import Waypoints
from controller.trajectories.yaw import (
    BoundAnalytic,
    BoundFixed,
    YawFixed,
    YawLookAt,
    YawMode,
    YawTangent,
)


class Trajectory(Reference):
    """Reference eta_r = [p(t), psi(t)] from a :class:`Path` and a :class:`YawMode`.

    ``duration`` is the path's (one lap for periodic paths, None for Hover). Units: m, rad;
    eta_dot in m/s, rad/s; eta_ddot in m/s^2, rad/s^2; ENU, yaw CCW from +x, unwrapped.
    """

    def __init__(self, path: Path, yaw: YawMode) -> None:
        if not isinstance(path, Path):
            raise ValueError(f"trajectory: path must be a Path, got {type(path).__name__}")
        if not isinstance(yaw, YawMode):
            raise ValueError(f"trajectory: yaw must be a YawMode, got {type(yaw).__name__}")
        self.path = path
        self.yaw = yaw
        self.duration = path.duration
        self.period = path.period
        self._yaw = yaw.bind(path)
        # circles/helices with the tangent or a fixed yaw: rows written in one pass (the
        # common flight references; same numbers as the general evaluation below)
        self._one_pass = isinstance(path, Circle) and isinstance(
            self._yaw, BoundAnalytic | BoundFixed
        )
        self._fixed_yaw = float(self._yaw.yaw) if isinstance(self._yaw, BoundFixed) else None

    def sample_many(self, ts: np.ndarray) -> RefBatch:
        ts = as_times(ts)
        if self._one_pass:
            path = self.path
            assert isinstance(path, Circle)
            eta, ed, edd = path.reference_rows(ts, self._fixed_yaw)
            return RefBatch(t=ts, eta=eta, eta_dot=ed, eta_ddot=edd)
        s = self.path.evaluate(ts)
        psi, dpsi, ddpsi = self._yaw.evaluate(s)
        return RefBatch(
            t=ts,
            eta=np.column_stack([s.p, psi]),
            eta_dot=np.column_stack([s.v, dpsi]),
            eta_ddot=np.column_stack([s.a, ddpsi]),
        )


TRAJECTORY_KINDS: dict[str, type[Path]] = {
    "hover": Hover,
    "line": Line,
    "circle": Circle,
    "figure_eight": FigureEight,
    "helix": Helix,
    "waypoints": Waypoints,
}

YAW_KINDS: dict[str, type[YawMode]] = {
    "fixed": YawFixed,
    "tangent": YawTangent,
    "look_at": YawLookAt,
}


def _construct(ctx: str, cls: type, params: dict[str, object]) -> object:
    sig = inspect.signature(cls.__init__)
    accepted = [p for p in sig.parameters if p != "self"]
    unknown = sorted(set(params) - set(accepted))
    if unknown:
        raise ValueError(f"{ctx}: unknown parameter(s) {unknown}; accepted: {accepted}")
    missing = [
        name
        for name, p in sig.parameters.items()
        if name != "self" and p.default is inspect.Parameter.empty and name not in params
    ]
    if missing:
        raise ValueError(f"{ctx}: missing required parameter(s) {missing}")
    return cls(**params)


def make_trajectory(kind: str, yaw: YawMode | None, **params: object) -> Trajectory:
    """Build a :class:`Trajectory` from a kind name and the path's constructor keywords.

    ``kind`` in {"hover", "line", "circle", "figure_eight", "helix", "waypoints"}; ``yaw`` a
    :class:`YawMode` (None means ``YawFixed(0.0)``). Raises ValueError naming the bad kind or
    parameter.
    """
    if kind not in TRAJECTORY_KINDS:
        raise ValueError(
            f"unknown trajectory kind {kind!r}; expected one of {sorted(TRAJECTORY_KINDS)}"
        )
    if yaw is None:
        yaw = YawFixed(0.0)
    if not isinstance(yaw, YawMode):
        raise ValueError(
            f"{kind}: yaw must be a YawMode (YawFixed/YawTangent/YawLookAt), got {yaw!r}"
        )
    path = _construct(kind, TRAJECTORY_KINDS[kind], params)
    return Trajectory(path, yaw)  # type: ignore[arg-type]


def make_yaw(mode: str, **params: object) -> YawMode:
    """Build a :class:`YawMode`: ``mode`` in {"fixed", "tangent", "look_at"} + its keywords."""
    if mode not in YAW_KINDS:
        raise ValueError(f"unknown yaw mode {mode!r}; expected one of {sorted(YAW_KINDS)}")
    return _construct(f"yaw {mode}", YAW_KINDS[mode], params)  # type: ignore[return-value]
