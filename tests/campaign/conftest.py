"""Fixtures for the campaign tests: short missions, spec writers, one local Ray per module."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]

#: The paper mission's circle and obstacle, 2 s of tracking, no solve deadline (so a trial's
#: result cannot depend on how loaded the machine is).
SHORT_MISSION = """
name = "short_circle"
[vehicle]
tau = [0.5, 0.5, 0.333, 0.2]
u_max = 1.0
takeoff_altitude = 1.5
[trajectory]
type = "circle"
center = [-2.0, 0.0, 1.5]
radius = 2.0
period = 20.0
[[obstacles]]
name = "pole-top"
center = [-2.0, 2.0, 1.5]
radius = 0.3
safety_radius = 0.8
[controller]
horizon = 10
solver = "fast"
[plan]
duration = 2.0
hold_s = 0.5
"""

HOVER_MISSION = """
name = "short_hover"
[vehicle]
tau = [0.5, 0.5, 0.333, 0.2]
u_max = 1.0
takeoff_altitude = 1.5
[trajectory]
type = "hover"
position = [0.0, 0.0, 1.5]
yaw = { mode = "fixed", yaw_deg = 0.0 }
[controller]
horizon = 10
[plan]
duration = 3.0
hold_s = 0.5
land = true
"""


def write_spec(tmp: Path, body: str, mission: str = SHORT_MISSION, name: str = "spec") -> Path:
    """A mission file ``mission.toml`` and a spec ``<name>.toml`` naming it, in ``tmp``."""
    (tmp / "mission.toml").write_text(mission, encoding="utf-8")
    p = tmp / f"{name}.toml"
    p.write_text(body, encoding="utf-8")
    return p


@pytest.fixture(scope="module")
def local_ray() -> Iterator[None]:
    """One local Ray (2 CPUs) shared by a module's tests; stopped afterwards by
    ``ray.shutdown()``, which ends the processes this ``ray.init`` started and no others
    (``ray stop --force`` would kill every Ray on the machine: another session's campaign)."""
    import ray

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        yield
    finally:
        ray.shutdown()


RAY_BIN = str(Path(sys.executable).parent / "ray")


def ray_stop_force() -> None:
    """``ray stop --force``: no Ray process of a test outlives it."""
    subprocess.run([RAY_BIN, "stop", "--force"], capture_output=True, timeout=60, check=False)
