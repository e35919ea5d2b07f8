"""Pairwise separation: of the fleet's references (planned, before flight) and of flown
positions (telemetry, records). Distances are between vehicle centres, shared ENU frame, m."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gcs.fleet.schema import Fleet, pair_key

#: Sampling step (s) of the references' separation check.
REFERENCE_DT_S = 0.01


@dataclass(frozen=True)
class PairApproach:
    """Closest approach of two vehicles: distance (m), when (s of fleet reference time) and
    where (shared ENU m)."""

    a: str
    b: str
    min_m: float
    t_s: float
    pos_a: np.ndarray  # (3,)
    pos_b: np.ndarray  # (3,)

    @property
    def key(self) -> str:
        return pair_key(self.a, self.b)


def reference_separation(fleet: Fleet, dt: float = REFERENCE_DT_S) -> list[PairApproach]:
    """Closest approach of every pair of references over the fleet's tracking window.

    All vehicles start tracking together (fleet reference time t = 0, after every vehicle has
    taken off); a vehicle whose tracking ends earlier holds at its reference's end, so the
    window is [0, longest tracking time] with each reference clamped to its own."""
    ts = np.arange(0.0, fleet.track_duration_s + 0.5 * dt, dt)
    pos = {v.name: v.reference_positions(ts) for v in fleet.vehicles}
    out: list[PairApproach] = []
    for a, b in fleet.pairs:
        d = np.linalg.norm(pos[a.name] - pos[b.name], axis=1)
        k = int(np.argmin(d))
        out.append(
            PairApproach(a.name, b.name, float(d[k]), float(ts[k]), pos[a.name][k], pos[b.name][k])
        )
    return out


def pairwise_min(
    tracks: dict[str, tuple[np.ndarray, np.ndarray]], tolerance_s: float = 0.1
) -> dict[str, tuple[float, float]]:
    """Minimum pairwise distance of flown tracks: ``tracks[name] = (t (n,) s, p (n, 3) shared
    ENU m)``, on a common clock. Each pair is compared at the samples of its first track, the
    other's position linearly interpolated there (only inside its time span and where its
    nearest sample is within ``tolerance_s``: no bridging of gaps). Returns
    ``{"a-b": (min m, t s)}`` in insertion order of ``tracks``; a pair with no common time is
    ``(inf, nan)``."""
    names = list(tracks)
    out: dict[str, tuple[float, float]] = {}
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            ta, pa = tracks[a]
            tb, pb = tracks[b]
            if len(ta) == 0 or len(tb) < 2:
                out[pair_key(a, b)] = (float("inf"), float("nan"))
                continue
            order = np.argsort(tb)
            tb, pb = tb[order], pb[order]
            j = np.clip(np.searchsorted(tb, ta), 1, len(tb) - 1)
            gap = np.minimum(np.abs(ta - tb[j - 1]), np.abs(tb[j] - ta))
            ok = (ta >= tb[0]) & (ta <= tb[-1]) & (gap <= tolerance_s)
            if not np.any(ok):
                out[pair_key(a, b)] = (float("inf"), float("nan"))
                continue
            pbi = np.stack([np.interp(ta[ok], tb, pb[:, c]) for c in range(3)], axis=1)
            d = np.linalg.norm(pa[ok] - pbi, axis=1)
            k = int(np.argmin(d))
            out[pair_key(a, b)] = (float(d[k]), float(ta[ok][k]))
    return out
