"""``gcs identify --write MISSION``: put fitted values into a mission's ``[vehicle]`` table.

Only the model keys change (and ``[controller] obstacle_margin``, below): ``tau`` and
``gain`` (or the diagonals of ``S`` and ``F`` when the mission gives the matrices:
S_ii = -1/tau, F_ii = gain/tau) on the fitted axes, and ``delay`` (one value for the vehicle:
the median of the fitted axes' delays) when a delay was fitted.
``[controller] obstacle_margin`` becomes the largest fitted ``horizon_error`` of x, y and z
(m, rounded up to the centimetre): the model's own position error over the mission's horizon,
by which the NMPC widens every obstacle's r_s. Everything else — other keys, other tables,
comments, blank lines, key order — is kept, by editing the document with tomlkit. The result
is re-validated as a mission before it is written (atomically: a temporary file renamed over
the original).
"""

from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path
from typing import Any

import tomlkit
from tomlkit.exceptions import TOMLKitError

from controller.model import DEFAULT_GAIN, DEFAULT_TAU
from gcs.mission import MissionError, load_mission

from .fit import AXES, AxisFit


class WriteError(ValueError):
    """The mission cannot be updated (message names the file and key)."""


def _round(v: float) -> float:
    return float(f"{v:.4g}")


def _set_vector(tbl: Any, key: str, default: tuple[float, ...], values: dict[int, float],
                path: Path) -> None:
    """Set entries of a 4-vector key in place (created from ``default`` if absent)."""
    if key not in tbl:
        arr = tomlkit.array()
        arr.extend(float(d) for d in default)
        tbl[key] = arr
    arr = tbl[key]
    if not isinstance(arr, list) or len(arr) != 4:
        raise WriteError(f"{path}: vehicle.{key}: expected a list of 4 numbers")
    for i, v in values.items():
        arr[i] = _round(v)


def _set_diag(tbl: Any, key: str, values: dict[int, float], path: Path) -> None:
    """Set diagonal entries of S or F (a 4-vector diagonal or a 4x4 matrix) in place."""
    m = tbl[key]
    if isinstance(m, list) and len(m) == 4 and all(isinstance(r, list) for r in m):
        for i, v in values.items():
            if len(m[i]) != 4:
                raise WriteError(f"{path}: vehicle.{key}[{i}]: expected 4 numbers")
            m[i][i] = _round(v)
    elif isinstance(m, list) and len(m) == 4:
        for i, v in values.items():
            m[i] = _round(v)
    else:
        raise WriteError(f"{path}: vehicle.{key}: expected 4 numbers or a 4x4 matrix")


def _table(doc: Any, name: str, path: Path) -> Any:
    """The document's top-level table ``name``, appended (empty) when absent."""
    if name not in doc:
        doc.add(tomlkit.nl())
        doc.add(name, tomlkit.table())
    tbl = doc[name]
    if not isinstance(tbl, dict):
        raise WriteError(f"{path}: {name}: must be a table")
    return tbl


def obstacle_margin(fits: dict[str, AxisFit]) -> float | None:
    """The largest finite ``horizon_error`` of the fitted x, y, z axes, rounded up to 0.01 m
    (None: none of them fitted or measured)."""
    errs = [f.horizon_error for ax, f in fits.items()
            if ax in ("x", "y", "z") and math.isfinite(f.horizon_error)]
    return math.ceil(max(errs) * 100.0 - 1e-9) / 100.0 if errs else None


def update_mission_text(text: str, fits: dict[str, AxisFit], path: Path,
                        write_delay: bool) -> str:
    """The mission ``text`` with its [vehicle] model keys set from ``fits`` (fitted axes only)."""
    try:
        doc = tomlkit.parse(text)
    except TOMLKitError as exc:
        raise WriteError(f"{path}: cannot parse TOML: {exc}") from None
    if not fits:
        raise WriteError(f"{path}: no fitted axis to write")
    veh = _table(doc, "vehicle", path)
    idx = {AXES.index(ax): f for ax, f in fits.items()}
    if "S" in veh or "F" in veh:
        if "S" not in veh or "F" not in veh:
            raise WriteError(f"{path}: vehicle: give both S and F, or neither")
        _set_diag(veh, "S", {i: -1.0 / f.tau_s for i, f in idx.items()}, path)
        _set_diag(veh, "F", {i: f.gain / f.tau_s for i, f in idx.items()}, path)
    else:
        _set_vector(veh, "tau", DEFAULT_TAU, {i: f.tau_s for i, f in idx.items()}, path)
        _set_vector(veh, "gain", DEFAULT_GAIN, {i: f.gain for i, f in idx.items()}, path)
    if write_delay:
        delays = sorted(f.delay_s for f in fits.values())
        mid = len(delays) // 2
        med = delays[mid] if len(delays) % 2 else 0.5 * (delays[mid - 1] + delays[mid])
        veh["delay"] = _round(max(med, 0.0)) if math.isfinite(med) else 0.0
    margin = obstacle_margin(fits)
    if margin is not None:
        _table(doc, "controller", path)["obstacle_margin"] = margin
    return tomlkit.dumps(doc)


def write_mission(path: Path, fits: dict[str, AxisFit], write_delay: bool) -> str:
    """Update ``path`` in place (validated, atomic); returns the new text."""
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise WriteError(f"{path}: cannot read: {exc}") from None
    new = update_mission_text(text, fits, path, write_delay)

    fd, tmp = tempfile.mkstemp(prefix=".identify-", suffix=".toml", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(new)
        try:
            load_mission(Path(tmp))
        except MissionError as exc:
            raise WriteError(f"{path}: the updated mission would be invalid: "
                             f"{str(exc).replace(tmp, str(path))}") from None
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return new
