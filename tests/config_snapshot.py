"""The configuration objects every bundled mission, fleet and campaign file (plus a few inline
missions that reach the schema's other branches) loads into, as plain JSON values.

``tests/test_bundled_configs.py`` compares them with ``tests/data/bundled_configs.json``,
written by ``python -m tests.config_snapshot`` before the schema was retyped, so a refactoring
of the loaders cannot change what a file means. Regenerate the fixture only for a deliberate
change of meaning (and say so in the commit).
"""

from __future__ import annotations

import dataclasses
import enum
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from campaign.spec import parse_spec
from controller.reference import Reference
from gcs.fleet.schema import parse_fleet
from gcs.mission import Mission, parse_mission

ROOT = Path(__file__).resolve().parents[1]
FIXTURE = ROOT / "tests" / "data" / "bundled_configs.json"
#: reference sample times per mission: 41 points over its tracking time
N_SAMPLES = 41

#: inline missions for the branches the bundled files do not reach (route, yaw modes, a line by
#: duration, every [controller] key, a cylinder, a geographic origin with fences and rally)
EXTRA_MISSIONS: dict[str, str] = {
    "route_look_at.toml": """
name = "route_look_at"
[trajectory]
type = "route"
points = [[0, 0, 1.5], [3, 0, 1.5], [3, 4, 2.0]]
max_speed = 0.8
speeds = [0.5, 1.0]
holds = [0, 2, 0.5]
acceptance_radius = [0, 0.3, 0]
yaw = { mode = "look_at", point = [1, 1, 1] }
[plan]
hold_s = 2
land_at = [1, 1]
governor_measure = "error"
start_ramp_s = 0.5
""",
    "line_fixed.toml": """
name = "line_fixed"
[vehicle]
S = [-2, -2, -3, -5]
F = [2, 2, 3, 5]
u_max = [1, 1, 0.5, 1]
delay = 0.1
[trajectory]
type = "line"
start = [0, 0, 1]
end = [4, 1, 2]
duration = 8
yaw = { mode = "fixed", yaw_deg = 30 }
[[obstacles]]
name = "post"
shape = "cylinder"
center = [2, 0.5, 1]
radius = 0.2
safety_radius = 0.6
[controller]
horizon = 12
delta = 0.04
Q = 3.0
R = [0.2, 0.2, 0.3, 0.1]
Q_terminal = [1, 1, 1, 0.5, 0.5, 0.5, 0.5, 0.5]
alpha1 = 1.5
alpha2 = 0.8
obstacle_lambda = 30
obstacle_k = 4
solver = "ipopt"
stability_constraint = true
constraint_near_obstacles = "enforce"
infeasible_constraint = "fallback"
obstacle_cost = true
obstacle_margin = 0.1
deadline_ms = 30
rk4_substeps = 2
disturbance_estimate = false
disturbance_time_constant = 2.0
delay_compensation = true
[safety]
abort_action = "hold"
geofence_min = [-5, -5, -0.5]
geofence_max = [8, 8, 5]
max_altitude = 4
max_tracking_error = 2
telemetry_timeout_s = 0.8
fence_margin = 0.3
[plan]
laps = 1.5
governor = false
""",
    "geo_fenced.toml": """
name = "geo_fenced"
[origin]
lat = 47.397742
lon = 8.545594
alt = 488.0
[trajectory]
type = "waypoints"
points = [[0.0, 0.0, 1.5], {lat = 47.39778, lon = 8.54563, alt = 2.0},
          {lat = 47.39778, lon = 8.54559, amsl = 490.5}]
max_speed = 0.8
max_accel = 0.5
[[fences]]
name = "field"
kind = "inclusion"
polygon = [{lat = 47.3976, lon = 8.5454}, {lat = 47.3980, lon = 8.5454},
           {lat = 47.3980, lon = 8.5459}, {lat = 47.3976, lon = 8.5459}]
[[fences]]
name = "tower"
kind = "exclusion"
center = [-3.0, 3.0]
radius = 1.0
[[rally]]
point = {lat = 47.39776, lon = 8.54560, alt = 0}
""",
    "circle_cw.toml": """
name = "circle_cw"
[trajectory]
type = "circle"
center = [0, 0, 2]
radius = 2
period = 12
phase_deg = 45
clockwise = true
""",
}


def plain(obj: Any) -> Any:
    """``obj`` as JSON values: dataclasses as dicts, arrays and tuples as lists, enums and paths
    as strings, non-finite floats as strings. Anything else is refused."""
    if isinstance(obj, enum.Enum):
        return plain(obj.value)
    if isinstance(obj, bool | int | str) or obj is None:
        return obj
    if isinstance(obj, float | np.floating):
        f = float(obj)
        return f if math.isfinite(f) else repr(f)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.ndarray):
        return plain(obj.tolist())
    if isinstance(obj, Path):
        p = obj.resolve()
        return str(p.relative_to(ROOT)) if p.is_relative_to(ROOT) else obj.name
    if isinstance(obj, list | tuple):
        return [plain(v) for v in obj]
    if isinstance(obj, dict):
        return {str(k): plain(v) for k, v in obj.items()}
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    raise TypeError(f"no plain form for {type(obj).__name__}")


def reference_values(ref: Reference, track_s: float) -> dict[str, Any]:
    """The reference sampled at :data:`N_SAMPLES` times over its tracking time."""
    ts = np.linspace(0.0, track_s, N_SAMPLES)
    b = ref.sample_many(ts)
    return {"type": type(ref).__name__, "duration": plain(ref.duration),
            "eta": plain(b.eta), "eta_dot": plain(b.eta_dot), "eta_ddot": plain(b.eta_ddot)}


def mission_values(m: Mission) -> dict[str, Any]:
    """Every field of a mission, the reference by its samples, the text by its length."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(m):
        v = getattr(m, f.name)
        if f.name == "reference":
            out[f.name] = reference_values(v, m.plan.track_duration_s)
        elif f.name == "text":
            out[f.name] = len(v)
        else:
            out[f.name] = plain(v)
    return out


def fleet_values(text: str, path: Path) -> dict[str, Any]:
    fleet = parse_fleet(text, path)
    out: dict[str, Any] = {}
    for f in dataclasses.fields(fleet):
        v = getattr(fleet, f.name)
        if f.name == "vehicles":
            out[f.name] = [
                {g.name: (mission_values(getattr(veh, g.name)) if g.name == "mission"
                          else plain(getattr(veh, g.name))) for g in dataclasses.fields(veh)}
                for veh in v
            ]
        elif f.name == "text":
            out[f.name] = len(v)
        else:
            out[f.name] = plain(v)
    return out


def campaign_values(text: str, path: Path) -> dict[str, Any]:
    spec = parse_spec(text, path)
    out = {f.name: plain(getattr(spec, f.name)) for f in dataclasses.fields(spec)}
    out["text"] = len(spec.text)
    out["missions"] = [
        {"key": m.key, "path": plain(m.path), "name": m.name, "text": len(m.text)}
        for m in spec.missions
    ]
    out["sha"] = spec.sha
    return out


def bundled_files() -> list[Path]:
    """Every bundled mission, fleet and campaign file."""
    return sorted(p for d in ("missions", "fleets", "campaigns") for p in (ROOT / d).glob("*.toml"))


def values_of(path: Path) -> dict[str, Any]:
    """The plain values of one bundled file, by its folder's kind."""
    text = path.read_text(encoding="utf-8")
    kind = path.parent.name
    if kind == "missions":
        return mission_values(parse_mission(text, path))
    if kind == "fleets":
        return fleet_values(text, path)
    return campaign_values(text, path)


def snapshot() -> dict[str, Any]:
    """{relative path or ``inline/NAME``: values} of every bundled file and extra mission."""
    out = {str(p.relative_to(ROOT)): values_of(p) for p in bundled_files()}
    for name, text in EXTRA_MISSIONS.items():
        out[f"inline/{name}"] = mission_values(parse_mission(text, Path(name)))
    return out


if __name__ == "__main__":
    FIXTURE.write_text(json.dumps(snapshot(), indent=1, sort_keys=True) + "\n")
    sys.stdout.write(f"wrote {FIXTURE.relative_to(ROOT)}\n")
