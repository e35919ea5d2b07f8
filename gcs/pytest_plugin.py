"""pytest plugin (entry point ``pytest11: gcs_lockstep``): fixtures for loop-in-the-mock
tests in lockstep. Installed with the station; nothing to configure.

* ``lockstep_flight``: a function ``fly(mission, *, seed=0, mock_options=None, name=None)``
  that flies the mission file against a ``sitl-mock --lockstep`` into a fresh directory under
  the test's ``tmp_path`` and returns a :class:`gcs.testing.LockstepFlight` (result, exit
  code, summary, the mock's own summary, the run directory with control.csv and the tlog).
* ``lockstep_link``: a function ``open(mission, *, seed=0, mock_options=None)`` returning a
  context manager with a connected lockstep :class:`gcs.link.VehicleLink`.

Example (docs/examples/test_my_mission.py)::

    def test_my_mission_keeps_clear(lockstep_flight):
        flight = lockstep_flight("missions/my_mission.toml", mock_options={"wind": "1,0,0"})
        assert flight.exit_code == 0
        assert min(flight.summary["min_clearance_m"]) > 0.2
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from gcs.testing import LockstepFlight, fly_lockstep
from gcs.testing import lockstep_link as _lockstep_link


@pytest.fixture
def lockstep_flight(tmp_path: Path) -> Callable[..., LockstepFlight]:
    """Fly a mission in lockstep (see the module docstring)."""
    count = [0]

    def fly(
        mission: str | Path,
        *,
        seed: int = 0,
        mock_options: dict[str, Any] | list[str] | None = None,
        name: str | None = None,
        strict: bool = False,
    ) -> LockstepFlight:
        count[0] += 1
        out = tmp_path / (name or f"flight{count[0]}")
        return fly_lockstep(mission, out, seed=seed, mock_options=mock_options, strict=strict)

    return fly


@pytest.fixture
def lockstep_link() -> Callable[..., Any]:
    """Open a lockstep link to a fresh mock (see the module docstring)."""
    return _lockstep_link
