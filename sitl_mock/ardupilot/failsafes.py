"""ArduCopter's timers and failsafes: the EKF getting GPS ``prearm_s`` after start (and the
pre-arm failures repeated every 30 s until then), the land detector (landed 1 s after
touchdown), LAND's disarm after MOT_SPOOL_TIME, DISARM_DELAY, and the GCS failsafe
(FS_GCS_ENABLE, FS_GCS_TIMEOUT). Times are simulated seconds, checked once per physics step.
"""

from __future__ import annotations

from mavcommon import ardupilot as ap

from .. import vehicle as V

#: ArduCopter's land detector: landed conditions must hold this long (s).
LAND_DETECTOR_TRIGGER_S = 1.0


class CopterFailsafes:
    """Timers and failsafes of :class:`sitl_mock.ardupilot.CopterVehicle` (a mixin overriding
    PX4's of :mod:`sitl_mock.vehicle.failsafes`)."""

    def gcs_heartbeat(self) -> None:
        self.last_gcs_heartbeat = self.t
        self.gcs_lost = False

    def _check_failsafes(self) -> None:
        p = self.params
        if not self.ekf_ready and self.t >= self.prearm_s:
            self.ekf_ready = True
            self.ekf_ready_t = round(self.t, 3)
            self.say(V.SEV_INFO, "EKF3 IMU0 origin set")
            self.say(V.SEV_INFO, "EKF3 IMU0 is using GPS")
        if not self.ekf_ready and not self.armed and self.t >= self._next_prearm_report:
            self._next_prearm_report += 30.0  # ArduPilot repeats prearm failures every 30 s
            for text in self._prearm_failures():
                self.say(V.SEV_CRITICAL, text)
        if not self.armed:
            self.land_complete = self.on_ground  # disarmed: landed exactly when on the ground
            return
        # land detector
        if not self.land_complete and not self.taking_off:
            if self.on_ground and not self._climbing_commanded():
                if self._landed_candidate is None:
                    self._landed_candidate = self.t
                elif self.t - self._landed_candidate >= LAND_DETECTOR_TRIGGER_S:
                    self.land_complete = True
                    self.land_complete_since = self.t
            else:
                self._landed_candidate = None
        elif self.land_complete and self.height > V.AIRBORNE_HEIGHT:
            self.land_complete = False
            self.land_complete_since = None
        if self.land_complete:
            self._landed_candidate = None
        # LAND (and RTL's landing) disarm once landed and spooled down
        landing = self.mode == ap.LAND or (self.mode == ap.RTL and self.rtl_phase == "land")
        since = self.land_complete_since
        if landing and self.land_complete and since is not None \
                and self.t - since >= float(p["MOT_SPOOL_TIME"]):
            self.disarm(force=True, reason="landed")
            return
        # DISARM_DELAY: landed (or never taken off) with the throttle at idle
        delay = int(p["DISARM_DELAY"])
        if self.land_complete and not self.taking_off and delay > 0:
            if self._disarm_timer is None:
                self._disarm_timer = self.t
            elif self.t - self._disarm_timer >= delay:
                self.disarm(force=True, reason="DISARM_DELAY")
                return
        else:
            self._disarm_timer = None
        # GCS failsafe
        act = int(p["FS_GCS_ENABLE"])
        if (act != 0 and self.last_gcs_heartbeat is not None and not self.gcs_lost
                and self.t - self.last_gcs_heartbeat > float(p["FS_GCS_TIMEOUT"])):
            self.gcs_lost = True
            self.say(V.SEV_CRITICAL, "GCS Failsafe")
            if self.land_complete:
                self.disarm(force=True, reason="GCS failsafe")
                return
            target = {5: ap.LAND, 7: ap.BRAKE}.get(act, ap.RTL)
            self.counters.failsafes.append({"t": round(self.t, 3), "why": "GCS link lost",
                                            "action": ap.copter_mode_name(target)})
            self._set_mode(target)
