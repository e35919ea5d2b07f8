"""gcs.link.transport over 127.0.0.1: the receive thread survives a callback that raises on
every frame (each is counted), keeps logging frames to the tlog, and the GCS heartbeat
thread keeps sending at its period."""

from __future__ import annotations

import os
import time
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

from gcs.link.transport import MavTransport  # noqa: E402
from sitl_mock.testing import held_udp_port  # noqa: E402

mavlink = mavutil.mavlink


def test_receive_thread_survives_a_raising_callback(tmp_path):
    port = held_udp_port()
    seen: list[str] = []

    def boom(msg: Any, _now: float) -> None:
        seen.append(msg.get_type())
        raise ZeroDivisionError("decoder bug")

    tr = MavTransport(
        f"udpin:127.0.0.1:{port}",
        on_message=boom,
        on_idle=lambda _now: None,
        heartbeat_period_wall_s=0.05,
        tlog_path=tmp_path / "t.tlog",
    )
    tr.start()
    peer = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{port}", source_system=1, source_component=1, dialect="common"
    )
    try:
        for _ in range(20):
            peer.mav.heartbeat_send(2, 12, 0, 0, 3)
            time.sleep(0.01)
        deadline = time.monotonic() + 5
        while tr.callback_errors < 20 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert tr.receiving and tr.callback_errors >= 20
        assert tr.last_callback_error == "HEARTBEAT: ZeroDivisionError: decoder bug"
        # our heartbeats reached the peer meanwhile (GCS type, from 255/190)
        hb = peer.recv_match(type="HEARTBEAT", blocking=True, timeout=3)
        assert hb is not None and hb.type == mavlink.MAV_TYPE_GCS
        assert (hb.get_srcSystem(), hb.get_srcComponent()) == (255, 190)
    finally:
        tr.close()
        peer.close()
    assert not tr.receiving and tr.callback_errors == len(seen)
    log = mavutil.mavlink_connection(str(tmp_path / "t.tlog"), dialect="common")
    n_vehicle = 0
    while (m := log.recv_match(type="HEARTBEAT")) is not None:
        n_vehicle += m.get_srcSystem() == 1
    assert n_vehicle >= 20  # logged although the callback failed on each
