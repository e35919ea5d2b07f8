"""The separation guard of a fleet vehicle's velocity command (pure geometry, ENU world frame,
m, m/s, s).

The NMPC's neighbour term is a cost, not a constraint: squeezed between several neighbours, or
on a step that is not flown (a missed deadline: the certified fallback saturate(h(x)), which
knows nothing of the others), a vehicle can be commanded towards another one at speed. The
guard removes from a command every velocity component that closes the distance to a neighbour
inside its *guard radius*:

    for every neighbour j with d_j = |q_j - p| < R_j,  n_j = (q_j - p) / d_j:
        v_guarded = argmin |w - v|  subject to  n_j . w <= 0  for all such j

(the Euclidean projection of v onto a polyhedral cone, exact, by enumerating its faces; a
neighbour coinciding with p gives no direction and the command 0, which is always allowed).
With ``horizontal`` (cylindrical neighbours) distances and directions are horizontal only and
the vertical velocity is left as it is.

The guard radius is the limit plus the distance the pair still closes once both stop closing
(:func:`guard_radii`): with first-order velocity loops of slowest time constant tau, a closing
speed c decays as c e^(-t / tau) once its command is 0, so it covers at most c tau more:

    R_j = min_separation + margin + (tau + 2 delta) (max(c_own, 0) + max(c_j, 0))

with c_own = v . n_j the vehicle's own closing speed (measured), c_j = -v_j . n_j the
neighbour's (from its published prediction), and 2 delta for the steps between measurement
and effect (a caller whose loop runs late gives its real step interval instead of delta).
Both vehicles of a pair guard against each other, so a pair whose closing speeds are known
stays outside ``min_separation`` (up to the model's fidelity and the telemetry's age); a
vehicle that does not react (``yielding = "priority"``: a vehicle ahead in the order)
is covered only by the other's stop.

Contract: a guarded command never has a positive component towards a neighbour inside its
guard radius. The allowed commands form a cone, so scaling a guarded command by a positive
factor (the uniform saturation :func:`scale_to_box`) keeps it allowed, which clipping per axis
would not."""

from __future__ import annotations

import itertools

import numpy as np

#: Violation (m/s) of a cone constraint accepted as met (rounding).
TOLERANCE = 1e-9


def guard_velocity(
    v_world: np.ndarray,
    position: np.ndarray,
    neighbours: np.ndarray,
    radius: float | np.ndarray,
    horizontal: bool = False,
) -> tuple[np.ndarray, int]:
    """The command ``v_world`` (3,) ENU m/s of a vehicle at ``position`` (3,) ENU m, guarded
    against ``neighbours`` (m, 3) ENU m (NaN rows: unknown, ignored) nearer than ``radius``
    (m; one for all, or (m,) one each). Returns (guarded velocity (3,), number of near
    neighbours)."""
    v = np.asarray(v_world, dtype=float).reshape(3)
    p = np.asarray(position, dtype=float).reshape(3)
    q = np.asarray(neighbours, dtype=float).reshape(-1, 3)
    radii = np.broadcast_to(np.asarray(radius, dtype=float), (len(q),))
    known = np.all(np.isfinite(q), axis=1)
    q, radii = q[known], radii[known]
    rel = q - p
    if horizontal:
        rel[:, 2] = 0.0
    d = np.linalg.norm(rel, axis=1)
    near = d < radii
    if not np.any(near):
        return v.copy(), 0
    n_near = int(np.count_nonzero(near))
    if np.any(d[near] <= 1e-9):  # on top of a neighbour: no direction is known to open
        return _stop(v, horizontal), n_near
    normals = rel[near] / d[near, None]
    if np.all(normals @ v <= TOLERANCE):
        return v.copy(), n_near
    return _project_cone(v, normals), n_near


def guard_radii(
    position: np.ndarray,
    velocity: np.ndarray,
    neighbours: np.ndarray,
    neighbour_velocities: np.ndarray,
    min_separation: float,
    stop_time_s: float,
    margin_m: float = 0.05,
    horizontal: bool = False,
) -> np.ndarray:
    """Guard radius (m,) m of each neighbour (see the module docstring): ``position`` (3,) m and
    measured ``velocity`` (3,) m/s of the vehicle, ``neighbours`` (m, 3) m and their velocities
    (m, 3) m/s (NaN: unknown, taken as 0; a NaN position's radius is meaningless and
    :func:`guard_velocity` ignores that row), all ENU world;
    ``stop_time_s`` = tau + 2 delta."""
    p = np.asarray(position, dtype=float).reshape(3)
    v = np.asarray(velocity, dtype=float).reshape(3)
    q = np.asarray(neighbours, dtype=float).reshape(-1, 3)
    vq = np.nan_to_num(np.asarray(neighbour_velocities, dtype=float).reshape(-1, 3), nan=0.0)
    rel = q - p
    if horizontal:
        rel[:, 2] = 0.0
    d = np.linalg.norm(rel, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        n = np.where(d[:, None] > 1e-9, rel / d[:, None], 0.0)
    closing = np.maximum(n @ v, 0.0) + np.maximum(-np.sum(n * vq, axis=1), 0.0)
    return min_separation + margin_m + stop_time_s * closing


def slowest_time_constant(S: np.ndarray) -> float:
    """Slowest time constant (s) of the translational velocity loops v_dot = S v + F u: 1 / the
    smallest decay rate -Re(eig) of S's 3x3 translational block (raises if it does not
    decay)."""
    rates = -np.real(np.linalg.eigvals(np.asarray(S, dtype=float)[0:3, 0:3]))
    if not np.all(rates > 0.0):
        raise ValueError(f"the velocity loops do not decay: eig(S[:3, :3]) rates {rates}")
    return float(1.0 / np.min(rates))


def _stop(v: np.ndarray, horizontal: bool) -> np.ndarray:
    out = np.zeros(3)
    if horizontal:
        out[2] = v[2]
    return out


def _project_cone(v: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Projection of v onto {w : normals @ w <= 0}, exact: the projection lies on a face of the
    cone, whose span is the null space of at most two of the normals (three independent ones
    leave only 0). Every such candidate (v projected onto that null space) that is in the cone
    is a point of the cone, and the projection is among them, so it is the nearest of them."""
    best = np.zeros(3)
    best_d = float(v @ v)
    m = len(normals)
    subsets = [(j,) for j in range(m)] + list(itertools.combinations(range(m), 2))
    for sub in subsets:
        a = normals[list(sub)]  # (k, 3)
        lam, *_ = np.linalg.lstsq(a @ a.T, a @ v, rcond=None)
        w = v - a.T @ lam
        if np.all(normals @ w <= TOLERANCE):
            d = float((w - v) @ (w - v))
            if d < best_d:
                best, best_d = w, d
    return best


def scale_to_box(u: np.ndarray, u_max: np.ndarray) -> np.ndarray:
    """``u`` scaled by one factor in (0, 1] so that |u_i| <= u_max_i (direction kept)."""
    u = np.asarray(u, dtype=float)
    lim = np.asarray(u_max, dtype=float)
    big = np.abs(u) > lim
    if not np.any(big):
        return u.copy()
    return u * float(np.min(lim[big] / np.abs(u[big])))
