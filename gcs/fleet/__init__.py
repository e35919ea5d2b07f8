"""Fleets: several vehicles in one shared ENU frame, each flying its own NMPC mission.

* ``gcs.fleet.schema``: fleet files (``fleets/README.md``) -> :class:`Fleet` with one
  local-frame :class:`~gcs.mission.Mission` per vehicle.
* ``gcs.fleet.separation``: pairwise closest approach of references and of flown tracks.
* ``gcs.fleet.check``: ``gcs check FLEET``.
"""

from gcs.fleet.check import check_fleet, separation_findings
from gcs.fleet.schema import (
    BUNDLED_MOCK,
    SEPARATION_ACTIONS,
    Fleet,
    FleetVehicle,
    is_fleet_document,
    load_fleet,
    pair_key,
    parse_fleet,
)
from gcs.fleet.separation import PairApproach, pairwise_min, reference_separation

__all__ = [
    "BUNDLED_MOCK",
    "SEPARATION_ACTIONS",
    "Fleet",
    "FleetVehicle",
    "PairApproach",
    "check_fleet",
    "is_fleet_document",
    "load_fleet",
    "pair_key",
    "pairwise_min",
    "parse_fleet",
    "reference_separation",
    "separation_findings",
]
