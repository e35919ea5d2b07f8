"""gcs params: the .params format, both integer encodings, diff, and pull/push against the
bundled mock in both dialects (a wall-clock mock: no flight)."""

from __future__ import annotations

import struct
from pathlib import Path

import pytest
from typer.testing import CliRunner

from gcs.cli import app
from gcs.link import VehicleLink
from gcs.params import qgc
from gcs.params.client import ParamClient, WriteStatus
from gcs.params.diff import Change, diff, fleet_diff
from gcs.params.push import Problem, apply_push, plan_push
from gcs.params.qgc import Param, ParamFileError, ParamSet
from gcs.params.wire import Encoding, ParamType, decode, encode, format_value
from sitl_mock.launcher import running_mock


def test_int32_is_bytewise_on_px4_and_cast_on_ardupilot() -> None:
    wire = encode(10016, ParamType.INT32, Encoding.BYTEWISE)
    assert wire == struct.unpack("<f", struct.pack("<i", 10016))[0]
    assert wire != 10016.0 and decode(wire, ParamType.INT32, Encoding.BYTEWISE) == 10016
    assert encode(-3, ParamType.INT32, Encoding.BYTEWISE) != -3.0
    assert decode(encode(-3, ParamType.INT32, Encoding.BYTEWISE), ParamType.INT32,
                  Encoding.BYTEWISE) == -3
    assert encode(10016, ParamType.INT32, Encoding.C_CAST) == 10016.0
    assert decode(255.0, ParamType.INT16, Encoding.C_CAST) == 255
    assert decode(0.15, ParamType.REAL32, Encoding.BYTEWISE) == pytest.approx(0.15)
    with pytest.raises(ValueError, match="not an integer"):
        encode(1.5, ParamType.INT32, Encoding.BYTEWISE)
    with pytest.raises(ValueError, match="outside INT8"):
        encode(300, ParamType.INT8, Encoding.C_CAST)


def test_qgc_file_round_trip_and_errors(tmp_path: Path) -> None:
    ps = ParamSet({"MPC_XY_VEL_MAX": Param("MPC_XY_VEL_MAX", 12.0, ParamType.REAL32),
                   "BAT_LOW_THR": Param("BAT_LOW_THR", 0.15, ParamType.REAL32),
                   "SYS_AUTOSTART": Param("SYS_AUTOSTART", 4001, ParamType.INT32)}, sysid=3,
                  header=["Stack: PX4"])
    f = qgc.write(ps, tmp_path / "a.params")
    text = f.read_text()
    assert "# Vehicle-Id Component-Id Name Value Type" in text
    assert "3\t1\tBAT_LOW_THR\t0.15\t9" in text and "3\t1\tSYS_AUTOSTART\t4001\t6" in text
    back = qgc.read(f)
    assert back.sysid == 3 and back.values() == ps.values() and not diff(ps, back)
    # QGC writes full float precision: the same float32
    q = qgc.parse("1\t1\tBAT_LOW_THR\t0.150000005960464478\t9\n")
    assert not diff(q, ParamSet({"BAT_LOW_THR": ps["BAT_LOW_THR"]}))
    for bad, why in (("1\t1\tX\t1\n", "4 tab-separated fields"),
                     ("1\t1\tX\tabc\t9\n", "not a number"),
                     ("1\t1\tX\t1.5\t6\n", "not an integer"),
                     ("1\t1\tX\t1\t42\n", "no MAV_PARAM_TYPE"),
                     ("1\t1\tX\t1\t6\n1\t1\tX\t2\t6\n", "given twice"),
                     ("# only a comment\n", "no parameter rows")):
        with pytest.raises(ParamFileError, match=why):
            qgc.parse(bad, "f.params")
    with pytest.raises(ParamFileError, match="cannot read"):
        qgc.read(tmp_path / "missing.params")


def test_diff_and_fleet_diff_mark_the_odd_vehicle() -> None:
    def ps(**kv: float) -> ParamSet:
        return ParamSet({k: Param(k, v, ParamType.REAL32 if isinstance(v, float)
                                  else ParamType.INT32) for k, v in kv.items()})

    a, b = ps(A=1.0, B=2, C=3.0), ps(A=1.0, B=3, D=4.0)
    rows = {r.name: r.change for r in diff(a, b)}
    assert rows == {"B": Change.VALUE, "C": Change.ONLY_A, "D": Change.ONLY_B}
    fleet = {"a": ps(X=1.0, Y=2.0), "b": ps(X=1.0, Y=2.0), "c": ps(X=1.5, Y=2.0)}
    (row,) = fleet_diff(fleet)
    assert row.name == "X" and row.majority == "1" and row.odd == ("c",)
    missing = {"a": ps(X=1.0), "b": ps(X=1.0), "c": ps(X=1.0, Z=3.0)}
    (row,) = fleet_diff(missing)
    assert row.name == "Z" and row.majority is None and row.odd == ("c",)
    assert format_value(1.5, ParamType.REAL32) == "1.5"


def test_plan_push_refuses_unknown_names_and_wrong_types() -> None:
    vehicle = ParamSet({"F": Param("F", 1.0, ParamType.REAL32),
                        "I": Param("I", 2, ParamType.INT32),
                        "S": Param("S", 5, ParamType.INT8)})
    wanted = ParamSet({"F": Param("F", 1.5, ParamType.REAL32),
                       "I": Param("I", 2.5, ParamType.REAL32),
                       "S": Param("S", 300, ParamType.INT32),
                       "NOPE": Param("NOPE", 1, ParamType.INT32)})
    plan = plan_push(wanted, vehicle)
    assert [c.name for c in plan.changes] == ["F"]
    assert {r.name: r.problem for r in plan.refused} == {
        "I": Problem.WRONG_TYPE, "S": Problem.OUT_OF_TYPE, "NOPE": Problem.UNKNOWN}


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_pull_then_push_against_the_mock(autopilot: str, tmp_path: Path) -> None:
    int_name, int_new = (("NAV_DLL_ACT", 3) if autopilot == "px4" else ("DISARM_DELAY", 4))
    float_name, float_new = (("MPC_XY_VEL_MAX", 7.5) if autopilot == "px4"
                             else ("WPNAV_SPEED", 750.0))
    range_name = "MPC_TKO_SPEED" if autopilot == "px4" else "GUID_TIMEOUT"
    extra = {"prearm_s": 0} if autopilot == "ardupilot" else {}
    with running_mock(speed=1, autopilot=autopilot, loss=0.1, seed=3, **extra) as mock:
        link = VehicleLink(mock.gcs_url)
        link.start()
        try:
            link.wait_heartbeat(10)
            with ParamClient(link, timeout_s=0.5) as pc:
                before = pc.fetch_all()  # complete despite 10 % loss
                assert len(before) >= 30
                assert before[int_name].ptype.is_int and before[int_name].value in (0, 10)
                assert pc.encoding is (Encoding.BYTEWISE if autopilot == "px4"
                                       else Encoding.C_CAST)
                path = qgc.write(before, tmp_path / "v.params")
                wanted = qgc.read(path)
                wanted.params[float_name] = Param(float_name, float_new, ParamType.REAL32)
                wanted.params[int_name] = Param(int_name, int_new, ParamType.INT32)
                wanted.params[range_name] = Param(range_name, 99.0, ParamType.REAL32)
                wanted.params["NO_SUCH_PARAM"] = Param("NO_SUCH_PARAM", 1, ParamType.INT32)
                wanted.params["MOCK_TAU_X"] = Param("MOCK_TAU_X", 2, ParamType.INT32)
                plan = plan_push(wanted, before)
                assert {r.name for r in plan.refused} == {"NO_SUCH_PARAM", "MOCK_TAU_X"}
                got = {o.change.name: o for o in apply_push(pc, plan)}
                assert got[float_name].ok and got[int_name].ok
                assert got[range_name].result.status is WriteStatus.REJECTED
                after = pc.fetch_all()
        finally:
            link.close()
    changed = {r.name for r in diff(before, after)}
    assert changed == {float_name, int_name}
    assert after[int_name].value == int_new and after[float_name].value == pytest.approx(float_new)


def test_px4_mock_ignores_a_set_of_the_wrong_type() -> None:
    """PX4 (mavlink_parameters.cpp) applies PARAM_SET only if its type is the parameter's."""
    with running_mock(speed=1) as mock:
        link = VehicleLink(mock.gcs_url)
        link.start()
        try:
            link.wait_heartbeat(10)
            with ParamClient(link, timeout_s=0.3, retries=1) as pc:
                res = pc.write("NAV_DLL_ACT", 2.0, ParamType.REAL32)
                assert res.status is WriteStatus.NO_ANSWER
                assert pc.read("NAV_DLL_ACT").value == 0
                assert pc.read("NO_SUCH_PARAM") is None
        finally:
            link.close()


def test_cli_pull_diff_push(tmp_path: Path) -> None:
    runner = CliRunner()
    with running_mock(speed=1) as mock:
        url = mock.gcs_url
        out = tmp_path / "px4.params"
        res = runner.invoke(app, ["params", "pull", "--connect", url, "--out", str(out)])
        assert res.exit_code == 0, res.output
        assert "parameters ->" in res.output and out.exists()
        res = runner.invoke(app, ["params", "diff", str(out), "--connect", url])
        assert res.exit_code == 0, res.output
        assert "0 parameter(s) differ" in res.output
        text = out.read_text().replace("\tCOM_OF_LOSS_T\t1\t9", "\tCOM_OF_LOSS_T\t0.8\t9")
        edited = tmp_path / "edited.params"
        edited.write_text(text)
        res = runner.invoke(app, ["params", "push", str(edited), "--connect", url], input="n\n")
        assert res.exit_code == 1 and "COM_OF_LOSS_T" in res.output
        assert "nothing written" in res.output
        res = runner.invoke(app, ["params", "diff", str(edited), "--connect", url])
        assert res.exit_code == 1 and "COM_OF_LOSS_T" in res.output
        res = runner.invoke(app, ["params", "push", str(edited), "--connect", url, "--yes"])
        assert res.exit_code == 0, res.output
        assert "verified" in res.output
        res = runner.invoke(app, ["params", "diff", str(edited), "--connect", url])
        assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["params", "diff", str(out), str(edited)])
    assert res.exit_code == 1 and "COM_OF_LOSS_T" in res.output
    bad = tmp_path / "bad.params"
    bad.write_text("1\t1\tX\n")
    res = runner.invoke(app, ["params", "diff", str(bad), str(out)])
    assert res.exit_code == 2 and "bad.params:1" in res.output


def test_cli_fleet_pull_marks_the_vehicle_that_differs(tmp_path: Path) -> None:
    def vehicle(name: str, x: float, autopilot: str) -> str:
        return (f'[[vehicles]]\nname = "{name}"\nautopilot = "{autopilot}"\n'
                f'home = [{x}, 0.0, 0.0]\n[vehicles.trajectory]\ntype = "hover"\n'
                f'position = [{x}, 0.0, 1.5]\n[vehicles.plan]\nduration = 5.0\n')

    fleet = tmp_path / "f.toml"
    fleet.write_text('name = "trio"\n' + vehicle("a", 0.0, "px4") + vehicle("b", 5.0, "px4")
                     + vehicle("c", 10.0, "ardupilot"))
    res = CliRunner().invoke(app, ["params", "pull", str(fleet), "--out", str(tmp_path / "p")])
    assert res.exit_code == 0, res.output
    assert all((tmp_path / "p" / f"{n}.params").exists() for n in "abc")
    line = next(ln for ln in res.output.splitlines() if ln.split()[:1] == ["MPC_XY_VEL_MAX"])
    assert "a=12  b=12  c=- <" in line, line
    assert "MAV_SYS_ID" in res.output  # each mock has its own system id
    assert "differ across 3 vehicles/files" in res.output and "c " in res.output.splitlines()[-1]
    res = CliRunner().invoke(app, ["params", "diff", str(fleet)])  # the fleet, pulled again
    assert res.exit_code == 1, res.output
    line = next(ln for ln in res.output.splitlines() if ln.split()[:1] == ["MPC_XY_VEL_MAX"])
    assert "a=12  b=12  c=- <" in line, line


def test_cli_push_names_each_bad_row_and_writes_the_rest(tmp_path: Path) -> None:
    """A file with a wrong type (INT32 NAV_DLL_ACT as REAL32), an unknown name, a value the
    vehicle rejects (MPC_TKO_SPEED 99 m/s, outside the mock's range) and one good change:
    each bad one named, the good one written and verified, nothing else touched."""
    runner = CliRunner()
    with running_mock(speed=1) as mock:
        url = mock.gcs_url
        before = tmp_path / "before.params"
        assert runner.invoke(app, ["params", "pull", "--connect", url, "--out",
                                   str(before)]).exit_code == 0
        text = before.read_text()
        for old, new in (("\tCOM_OF_LOSS_T\t1\t9", "\tCOM_OF_LOSS_T\t0.8\t9"),
                         ("\tNAV_DLL_ACT\t0\t6", "\tNAV_DLL_ACT\t1\t9"),
                         ("\tMPC_TKO_SPEED\t1.5\t9", "\tMPC_TKO_SPEED\t99\t9")):
            assert old in text, old
            text = text.replace(old, new)
        edited = tmp_path / "edited.params"
        edited.write_text(text + "1\t1\tNO_SUCH_PARAM\t1\t6\n")
        res = runner.invoke(app, ["params", "push", str(edited), "--connect", url, "--yes"])
        assert res.exit_code == 1, res.output
        out = res.output
        assert "refused  NAV_DLL_ACT" in out and "refused  NO_SUCH_PARAM" in out, out
        assert "COM_OF_LOSS_T" in out and "verified" in out, out
        assert "MPC_TKO_SPEED" in out and "REJECTED" in out, out
        assert "1 written and verified; not written:" in out, out
        for name in ("MPC_TKO_SPEED", "NAV_DLL_ACT", "NO_SUCH_PARAM"):
            assert name in out.splitlines()[-1], out
        after = tmp_path / "after.params"
        assert runner.invoke(app, ["params", "pull", "--connect", url, "--out",
                                   str(after)]).exit_code == 0
    res = runner.invoke(app, ["params", "diff", str(before), str(after)])
    changed = [ln.split()[1] for ln in res.output.splitlines() if ln.split()[:1] == ["value"]]
    assert res.exit_code == 1 and changed == ["COM_OF_LOSS_T"], res.output
    assert "1 parameter(s) differ" in res.output, res.output
