"""The mock's onboard log: the ULog and DataFlash writers read back by pyulog and pymavlink's
DFReader, and a log recorded from arming to disarming."""

from __future__ import annotations

import math
from pathlib import Path

from sitl_mock.log_formats import DataFlashWriter, ULogWriter


def test_ulog_writer_is_read_by_pyulog(tmp_path: Path) -> None:
    from pyulog import ULog

    w = ULogWriter(1000)
    w.info("sys_name", "PX4")
    w.param("MPC_XY_VEL_MAX", 12.0, False)
    w.param("NAV_DLL_ACT", 2, True)
    w.topic("vehicle_local_position", [("uint64_t", "timestamp"), ("float", "vx"),
                                       ("float[2]", "pair"), ("bool", "ok")])
    for i in range(20):
        w.data("vehicle_local_position", [1000 + i * 20000, 0.5 * i, 1.0, -1.0, True])
    w.log(6, 5000, "Armed by external command")
    path = tmp_path / "a.ulg"
    path.write_bytes(w.buf)
    u = ULog(str(path))
    d = u.get_dataset("vehicle_local_position").data
    assert list(d["vx"][:3]) == [0.0, 0.5, 1.0] and d["pair[1]"][0] == -1.0
    assert u.initial_parameters == {"MPC_XY_VEL_MAX": 12.0, "NAV_DLL_ACT": 2}
    assert u.msg_info_dict["sys_name"] == "PX4"
    assert [m.message for m in u.logged_messages] == ["Armed by external command"]


def test_dataflash_writer_is_read_by_dfreader(tmp_path: Path) -> None:
    from pymavlink import DFReader

    w = DataFlashWriter()
    w.define("XKF1", "QBccCfffffffccce",
             "TimeUS,C,Roll,Pitch,Yaw,VN,VE,VD,dPD,PN,PE,PD,GX,GY,GZ,OH")
    w.define("MSG", "QZ", "TimeUS,Message")
    w.write("MSG", 1, "ArduCopter V4.6.0")
    w.write("XKF1", 20000, 0, 1.5, -2.0, 350.25, 0.1, 0.2, 0.3, 0, 1, 2, 3, 0, 0, 0, 0)
    path = tmp_path / "a.bin"
    path.write_bytes(w.buf)
    r = DFReader.DFReader_binary(str(path))
    got = {}
    while (m := r.recv_match(type=["MSG", "XKF1"])) is not None:
        got[m.get_type()] = m
    assert got["MSG"].Message == "ArduCopter V4.6.0"
    x = got["XKF1"]
    assert (x.TimeUS, x.Roll, x.Yaw) == (20000, 1.5, 350.25)
    assert abs(x.VE - 0.2) < 1e-6 and abs(x.PD - 3.0) < 1e-6


def test_a_log_per_arming_and_the_protocol(tmp_path: Path) -> None:
    """Armed then disarmed on the ground: one log in the mock's log directory, listed and
    served byte for byte (LOG_DATA of 90 bytes, a count-0 LOG_DATA at its end)."""
    from pyulog import ULog

    from sitl_mock.launcher import running_mock
    from sitl_mock.testing import MavClient

    with running_mock(speed=5, log=str(tmp_path / "mock")) as mock, \
            MavClient(mock.api_url) as c:
        c.wait_heartbeat()
        c.mav.log_request_list_send(1, 1, 0, 0xFFFF)
        assert c.wait("LOG_ENTRY", timeout=2).num_logs == 0
        assert c.command(400, 1).result == 0
        c.drain(1.0)
        assert c.command(400, 0, 21196).result == 0
        c.drain(0.3)
        c.mav.log_request_list_send(1, 1, 0, 0xFFFF)
        e = c.wait("LOG_ENTRY", timeout=2)
        assert (e.num_logs, e.id) == (1, 0) and e.size > 1000
        c.mav.log_request_data_send(1, 1, e.id, e.size - 100, 1000)
        a = c.wait("LOG_DATA", lambda m: m.ofs == e.size - 100, 2)
        b = c.wait("LOG_DATA", lambda m: m.ofs == e.size - 10, 2)
        end = c.wait("LOG_DATA", lambda m: m.count == 0, 2)
        assert (a.count, b.count, end.ofs) == (90, 10, e.size)
    (f,) = (tmp_path / "mock" / "onboard").glob("*.ulg")
    data = f.read_bytes()
    assert len(data) == e.size and bytes(a.data) == data[e.size - 100:e.size - 10]
    u = ULog(str(f))
    names = {d.name for d in u.data_list}
    assert {"vehicle_local_position", "vehicle_attitude", "vehicle_status"} <= names
    t = u.get_dataset("vehicle_local_position").data["timestamp"]
    assert math.isclose((t[-1] - t[0]) / 1e6, 5.0, abs_tol=1.0)  # 1 s wall at speed 5


def test_old_logs_are_served_from_their_files_and_the_battery_is_swapped(tmp_path: Path) -> None:
    """``--battery-swap``: a drained battery is full again at every disarm; with a log
    directory, logs older than the last LOGS_IN_MEMORY are dropped from memory and served from
    their files, byte for byte (hours of flights keep the mock's memory flat)."""
    from sitl_mock.launcher import running_mock
    from sitl_mock.onboard_log import LOGS_IN_MEMORY
    from sitl_mock.testing import MavClient

    n = LOGS_IN_MEMORY + 2
    with running_mock(speed=50, log=str(tmp_path / "mock"), battery_swap=True) as mock, \
            MavClient(mock.api_url) as c:
        c.wait_heartbeat()
        for _ in range(n):
            assert c.command(400, 1).result == 0
            c.wait("SYS_STATUS", lambda m: 0 <= m.battery_remaining < 100, 10)
            assert c.command(400, 0, 21196).result == 0
            c.wait("SYS_STATUS", lambda m: m.battery_remaining == 100, 10)
        c.mav.log_request_list_send(1, 1, 0, 0xFFFF)
        first = c.wait("LOG_ENTRY", lambda m: m.id == 0, 2)
        assert first.num_logs == n
        c.mav.log_request_data_send(1, 1, 0, first.size - 100, 100)
        a = c.wait("LOG_DATA", lambda m: m.id == 0 and m.ofs == first.size - 100, 2)
    data = (tmp_path / "mock" / "onboard" / "log_000.ulg").read_bytes()
    assert len(data) == first.size and bytes(a.data[:a.count]) == data[-100:-10]
