"""The offboard parameters read from the vehicle and checked (:mod:`gcs.params.offboard`),
for the engine's preflight (through the autopilot modules' ``prepare``:
:func:`gcs.autopilot.base.ops_checks`) and ``gcs check --connect``. A REFUSE blocks
arming; a WARN is shown and flown."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from gcs.params.offboard import Dialect, ParamCheck, mission_checks, needed
from gcs.params.wire import Encoding, ParamType, decode

#: The INT32 parameters among those checked (PX4 sends them bytewise): from PX4's
#: commander_params.c / module.yaml and navigator/geofence_params.c; ArduPilot's arrive
#: C-cast, so need no table.
PX4_INT32 = frozenset({"COM_OBL_RC_ACT", "COM_RCL_EXCEPT", "NAV_RCL_ACT", "NAV_DLL_ACT",
                       "COM_DL_LOSS_T", "GF_ACTION"})

if TYPE_CHECKING:
    from gcs.link import VehicleLink


def read_values(link: VehicleLink, dialect: Dialect, timeout_s: float = 0.5,
                retries: int = 1) -> dict[str, float | None]:
    """name -> value of ``dialect``'s checked parameters (None: the vehicle did not answer),
    read together through ``link.get_params`` (a silent vehicle costs ``(retries + 1) *
    timeout_s``, not that per parameter); PX4's INT32 ones decoded bytewise."""
    out = link.get_params(list(needed(dialect)), timeout_wall_s=timeout_s, retries=retries)
    for name, raw in out.items():
        if raw is not None and dialect is Dialect.PX4 and name in PX4_INT32:
            out[name] = float(decode(raw, ParamType.INT32, Encoding.BYTEWISE))
    return out


def vehicle_checks(link: VehicleLink, dialect: Dialect, mission: Any,
                   timeout_s: float = 0.5) -> list[ParamCheck]:
    """Read ``dialect``'s offboard parameters from ``link`` and check them for ``mission``."""
    return mission_checks(dialect, read_values(link, dialect, timeout_s), mission)
