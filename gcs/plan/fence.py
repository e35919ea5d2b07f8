"""The whole-flight plan against the mission's ``[[fences]]`` (inclusion/exclusion polygons and
circles, ``controller.fences``), before arming.

Every phase's flown segment (the planned one; the predicted flight where the tracking phase
needed one) is resampled every :data:`SAMPLE_M` m along its path and its horizontal margin to
every fence is measured (positive on the allowed side). Refused (an error):

* the segment crosses a fence (margin < 0): the leg, how far beyond and where;
* it would trip the safety monitor: at some point, the way from there to where the vehicle
  would come to rest at the planned velocity (velocity x ``stop_time_s``, as
  ``gcs.safety.stop_point``; checked at :data:`STOP_SAMPLES` points along it) comes closer
  than ``[safety] fence_margin`` to a boundary: the monitor would hold the vehicle there, so
  the mission could not be flown to its end.

Rally points outside the allowed area are refused too. For a ``route`` trajectory the leg is
named by its waypoints (``leg 3 (point 2 -> 3)``); otherwise by the time in the phase.
ENU metres, seconds.
"""

from __future__ import annotations

import numpy as np

from controller.fences import Fence
from gcs.mission import Mission

#: Resampling step (m) along every segment.
SAMPLE_M = 0.05
#: Points checked on the way from a sample to its stop point (both ends included).
STOP_SAMPLES = 5


def _resample(t: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(times, points (m, 3), horizontal velocity (m, 2) m/s) every SAMPLE_M m along the
    polyline (the velocity of the polyline edge the sample lies on)."""
    if p.shape[0] < 2:
        return t[:1], p[:1], np.zeros((1, 2))
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        return t[:1], p[:1], np.zeros((1, 2))
    ss = np.union1d(np.arange(0.0, s[-1], SAMPLE_M), s)
    keep = np.concatenate([[True], np.diff(s) > 0])
    sk, tk, pk = s[keep], t[keep], p[keep]
    ts = np.interp(ss, sk, tk)
    ps = np.column_stack([np.interp(ss, sk, pk[:, i]) for i in range(3)])
    dt = np.diff(t)
    vh = np.diff(p[:, :2], axis=0) / np.where(dt > 0, dt, np.inf)[:, None]
    idx = np.clip(np.searchsorted(t, ts, side="right") - 1, 0, len(vh) - 1)
    return ts, ps, vh[idx]


def _leg_name(mission: Mission, phase: str, t: float) -> str:
    path = getattr(mission.reference, "path", None)
    if phase == "tracking" and hasattr(path, "leg_times"):
        for i, (t0, t1) in enumerate(path.leg_times()):
            if t <= t1 + 1e-9:
                return (f"leg {i + 1} (point {i} -> {i + 1})" if t >= t0 - 1e-9
                        else f"the hold at point {i}")
        return f"the hold at point {len(path.leg_times())}"
    return f"t = {t:.2f} s"


def check_fences(mission: Mission, phases: list) -> list[tuple[str, str]]:
    """(phase, text) of every refusal (module docstring) for the planned ``phases``
    (``gcs.plan.flight.PhaseResult``), and for the rally points (phase ``rally``)."""
    s = mission.safety
    fences: tuple[Fence, ...] = tuple(s.fences)
    if not fences:
        return []
    out: list[tuple[str, str]] = []
    for ph in phases:
        seg = ph.predicted if ph.predicted is not None else ph.planned
        if seg is None or ph.phase == "abort":
            continue
        ts, ps, vh = _resample(np.asarray(seg.t, float), np.asarray(seg.p, float))
        for f in fences:
            m = f.margin(ps[:, :2])
            i = int(np.argmin(m))
            if m[i] < 0:
                out.append((ph.phase, f"{_leg_name(mission, ph.phase, float(ts[i]))} crosses "
                            f"{f.describe()}: {-m[i]:.2f} m beyond its boundary at "
                            f"{_fmt(ps[i])}, t = {ts[i]:.2f} s"))
                continue
            ms = _stop_margins(f, ps[:, :2], vh * s.stop_time_s)
            j = int(np.argmin(ms))
            if ms[j] < s.fence_margin_m:
                speed = float(np.hypot(*vh[j]))
                out.append((ph.phase, f"{_leg_name(mission, ph.phase, float(ts[j]))} comes "
                            f"within {m[j]:.2f} m of {f.describe()} at {_fmt(ps[j])}, "
                            f"t = {ts[j]:.2f} s: stopping from {speed:.2f} m/s "
                            f"({s.stop_time_s:.2f} s) would end {ms[j]:.2f} m from it, inside "
                            f"[safety] fence_margin {s.fence_margin_m:g} m: the safety monitor "
                            "would hold there"))
    for k, r in enumerate(mission.rally):
        for f in fences:
            m = float(f.margin(np.asarray(r[:2]))[0])
            if m < 0:
                out.append(("rally", f"rally point {k} {_fmt(np.asarray(r))} is {-m:.2f} m "
                            f"beyond {f.describe()}"))
    return out


def _stop_margins(f: Fence, xy: np.ndarray, ahead: np.ndarray) -> np.ndarray:
    """Per sample, the smallest margin on the way from ``xy`` to ``xy + ahead`` (m)."""
    fr = np.linspace(0.0, 1.0, STOP_SAMPLES)
    pts = xy[:, None, :] + fr[None, :, None] * ahead[:, None, :]
    return f.margin(pts.reshape(-1, 2)).reshape(len(xy), STOP_SAMPLES).min(axis=1)


def _fmt(p: np.ndarray) -> str:
    return f"({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f})"
