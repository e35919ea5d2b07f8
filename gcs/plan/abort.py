"""Aborts in the whole-flight plan (:func:`plan_abort`): an abort is Hold, then land where
the vehicle stands (or at ``[plan] land_at``); the landing is checked from points of the
planned flight every :data:`ABORT_DT_S` s. ENU metres from home, seconds from the start of
each phase."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from gcs.mission import Mission
from gcs.plan.route import Airspace, find_landing
from gcs.plan.segments import Finding, PhaseResult, Segment, _fmt_p

#: Points of the flight this far apart in time (s); at most this many blocked points get a
#: full landing search.
ABORT_DT_S = 0.25
ABORT_MAX_SEARCHES = 60


def _resample(seg: Segment, dt: float) -> tuple[np.ndarray, np.ndarray]:
    if seg.t.size < 2 or seg.duration_s <= 0:
        return seg.t[:1], seg.p[:1]
    ts = np.arange(seg.t[0], seg.t[-1] + 1e-9, dt)
    ts = np.union1d(ts, seg.t[[0, -1]])
    ps = np.column_stack([np.interp(ts, seg.t, seg.p[:, i]) for i in range(3)])
    return ts, ps


def plan_abort(mission: Mission, space: Airspace, phases: list[PhaseResult]) -> PhaseResult:
    """Aborts: Hold, then land where the vehicle stands (or at land_at): the landing from
    points of the planned flight (the predicted one during tracking, where the reference was
    inside a margin) every :data:`ABORT_DT_S` s. A blocked descent is a note when
    a clear landing route exists from there, a warning where none does (the engine would hold
    there and say so)."""
    land_at = mission.plan.land_at
    how = (
        f"Hold, then land at land_at ({land_at[0]:.2f}, {land_at[1]:.2f})"
        if land_at is not None else "Hold, then land where it stands"
    )
    samples = _airborne_points(phases)
    if not samples:
        seg = Segment("abort", how, np.array([0.0]), np.zeros((1, 3)), grounded=True)
        return PhaseResult("abort", seg, [], [], seg, note="no airborne points")
    # reference points inside the margin are not where the vehicle will be (the tracking
    # check reports them; the NMPC steers around): analyse the others
    inside = {i for i, (_, _, p) in enumerate(samples) if space.clearance(p) < space.margin}
    skipped = len(inside)
    samples = [s for i, s in enumerate(samples) if i not in inside]
    skip_note = (
        f" ({skipped} sampled points inside an obstacle's margin left out)" if skipped else ""
    )
    if not samples:
        seg = Segment("abort", how, np.array([0.0]), np.zeros((1, 3)), grounded=True)
        return PhaseResult("abort", seg, [], [], seg, note="no sampled point clear" + skip_note)
    pts = np.stack([p for _, _, p in samples])
    blocked = _blocked_descents(pts, space, land_at)
    seg = Segment(
        "abort", how, np.array([s[1] for s in samples]), pts, grounded=True,
    )
    res = PhaseResult("abort", seg, [], [], seg)
    if blocked.size == 0:
        res.note = f"the landing is clear from all {len(samples)} sampled points" + skip_note
        return res
    res.blocked = True
    pick = blocked
    if pick.size > ABORT_MAX_SEARCHES:
        pick = blocked[np.linspace(0, blocked.size - 1, ABORT_MAX_SEARCHES).astype(int)]
    stranded = [i for i in pick if find_landing(pts[i], space, land_at) is None]
    res.note = (
        f"the straight landing is blocked from {blocked.size} of {len(samples)} sampled points "
        f"({_where(samples, blocked)}); "
        + (
            ("a clear landing route was found from each" if pick.size == blocked.size
             else f"a clear landing route was found from each of {pick.size} searched")
            if not stranded
            else f"no clear landing route from {len(stranded)} of {pick.size} searched"
        )
        + skip_note
    )
    res.findings += _stranded_findings(samples, stranded)
    return res


def _airborne_points(phases: list[PhaseResult]) -> list[tuple[str, float, np.ndarray]]:
    """(phase, t s, point ENU m) every :data:`ABORT_DT_S` s where the vehicle will be airborne:
    the planned segments, the predicted flight for tracking; the landing left out."""
    samples: list[tuple[str, float, np.ndarray]] = []
    for ph in phases:
        # where the vehicle will be: the planned segment, or the predicted tracking flight
        seg = ph.predicted if ph.predicted is not None else ph.planned
        if seg is None or ph.phase == "landing":
            continue
        ts, ps = _resample(seg, ABORT_DT_S)
        for t, p in zip(ts, ps, strict=True):
            if p[2] > 1e-6:
                samples.append((ph.phase, float(t), p))
    return samples


def _blocked_descents(pts: np.ndarray, space: Airspace,
                      land_at: Sequence[float] | None) -> np.ndarray:
    """Indices of the points whose landing (straight down, or across to ``land_at`` at their
    height and down there) comes inside an obstacle's margin."""
    if land_at is None:
        xy = pts[:, :2]
    else:
        xy = np.tile(np.asarray(land_at, dtype=float), (pts.shape[0], 1))
    tops = np.column_stack([xy, pts[:, 2]])
    bottoms = np.column_stack([xy, np.zeros(pts.shape[0])])
    cl = space.edges_clearance(tops, bottoms)
    if land_at is not None:
        cl = np.minimum(cl, space.edges_clearance(pts, tops))
    return np.flatnonzero(cl < space.margin)


def _where(samples: list[tuple[str, float, np.ndarray]], blocked: np.ndarray) -> str:
    """The blocked points as runs within one phase: ``tracking t = 1.00..2.50 s, ...``."""
    runs: list[list[int]] = []
    for i in blocked:
        if runs and runs[-1][-1] == i - 1 and samples[i - 1][0] == samples[i][0]:
            runs[-1].append(int(i))
        else:
            runs.append([int(i)])
    return ", ".join(
        f"{samples[r[0]][0]} t = {samples[r[0]][1]:.2f}..{samples[r[-1]][1]:.2f} s"
        for r in runs
    )


def _stranded_findings(samples: list[tuple[str, float, np.ndarray]],
                       stranded: list[int]) -> list[Finding]:
    """A warning for each of the first three points with no clear landing route, and one for
    the rest."""
    out = []
    for i in stranded[:3]:
        ph, t, p = samples[i]
        out.append(Finding(
            "warning", "abort",
            f"an abort during {ph} at t = {t:.2f} s {_fmt_p(p)} has no clear landing route: "
            "the station would hold there",
        ))
    if len(stranded) > 3:
        out.append(Finding(
            "warning", "abort", f"... and {len(stranded) - 3} more such points",
        ))
    return out
