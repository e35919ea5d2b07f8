"""The geofence floor against a real EKF's ground height (PX4 SIH, docs/sitl.md): heights are
measured from the estimate's height at arming, and the floor is no breach on the ground or
while landing. The mock's ``px4`` plant carries that estimator (sitl_mock.estimator)."""

from __future__ import annotations

import numpy as np
import pytest

from gcs.safety import GROUND_REF_MAX_M, fence_out, ground_reference
from sitl_mock.estimator import HeightEstimateError
from sitl_mock.plant import PRESETS

LO = np.array([-20.0, -20.0, -0.5])
HI = np.array([20.0, 20.0, 10.0])


def test_fence_out_heights_from_the_ground_and_the_floor_on_the_ground() -> None:
    p = np.array([0.0, 0.0, -0.55])  # PX4 SIH on the ground: 0.55 m below its origin
    assert fence_out(p, LO, HI)  # measured from the origin: out (the old rule)
    assert not fence_out(p, LO, HI, ground_z=-0.5)  # from the ground at arming: in
    assert not fence_out(np.array([0.0, 0.0, -1.5]), LO, HI, 0.0, landed_state=1)  # ON_GROUND
    assert not fence_out(np.array([0.0, 0.0, -1.5]), LO, HI, 0.0, landed_state=4)  # LANDING
    assert fence_out(np.array([0.0, 0.0, -1.5]), LO, HI, 0.0, landed_state=3)  # IN_AIR
    # the horizontal box and the ceiling hold in every state
    assert fence_out(np.array([25.0, 0.0, 0.0]), LO, HI, 0.0, landed_state=1)
    assert fence_out(np.array([0.0, 0.0, 9.8]), LO, HI, -0.5, landed_state=4)
    assert ground_reference(-3.0) == -GROUND_REF_MAX_M
    assert ground_reference(float("nan")) == 0.0


def test_px4_estimator_drifts_below_before_arming_and_sinks_at_touchdown() -> None:
    p = PRESETS["px4"]
    est = HeightEstimateError(p.ground_drift_m, p.ground_drift_tau, p.touchdown_sink_m)
    assert est.active
    e = [est.update(t, False, True, False) for t in np.arange(0.0, 20.0, 0.1)]
    assert e[-1] == pytest.approx(-p.ground_drift_m, abs=0.01)
    e_arm = est.update(20.0, True, True, False)
    assert est.update(25.0, True, False, True) == pytest.approx(e_arm)  # flying: frozen
    assert est.update(30.0, True, True, True) == pytest.approx(e_arm)  # touchdown instant
    assert est.update(35.0, True, True, True) == pytest.approx(e_arm - p.touchdown_sink_m,
                                                               abs=1e-3)
    off = HeightEstimateError(0.0, 3.0, 0.0)
    assert not off.active and off.update(10.0, False, True, False) == 0.0


@pytest.mark.integration
@pytest.mark.slow
def test_hover_on_the_px4_estimator_keeps_inside_the_fence(lockstep_flight) -> None:
    """Before the ground rule (772a18f) this flight exited 1: the touchdown sink left the floor
    during landing (the whole-flight measurement counted geofence breaches)."""
    flight = lockstep_flight("missions/hover.toml", mock_options={"plant": "px4"})
    s = flight.summary
    assert flight.exit_code == 0, (flight.result, s.get("result"))
    assert s["whole_flight"]["geofence_breaches"] == 0, s["whole_flight"]
    assert "ground reference" in (flight.run_dir / "events.jsonl").read_text()
