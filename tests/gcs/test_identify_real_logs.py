"""``gcs identify`` on real onboard logs (tests/fixtures/sitl, ``[onboard_logs]`` of
PROVENANCE.toml; docs/vehicle-files.md): a PX4 SIH ULog and an ArduCopter SITL DataFlash log
of an identification excitation, each with the station's tlog of the same flight. Each log
gives the documented fit; the tlog's and the onboard log's fits agree by the documented
amounts; the real logs cut short or damaged are refused with exit 2 and the reason, or used
up to where they stop, never a traceback. No SITL needed."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest
from typer.testing import CliRunner

from gcs.cli import app
from gcs.identify.fit import AxisFit, fit_flights
from gcs.identify.onboard import LogKind, read_any, sniff

FIX = Path(__file__).resolve().parents[2] / "tests" / "fixtures" / "sitl"
AXES = ("x", "y", "z", "yaw")
ULG = FIX / "px4_onboard_excitation.ulg"
BIN = FIX / "arducopter_onboard_excitation.bin"
#: the fixtures' size limit (bytes each)
MAX_FIXTURE_BYTES = 1_500_000

#: gcs identify (no --delay) on each file: (tau_s, gain) per axis (docs/vehicle-files.md)
FITS: dict[str, dict[str, tuple[float, float]]] = {
    "px4_onboard_excitation.ulg": {"x": (0.6546, 0.7751), "y": (0.5826, 0.7131),
                                   "z": (0.2294, 1.0254), "yaw": (0.4367, 0.9808)},
    "px4_onboard_excitation.tlog": {"x": (0.7544, 0.7832), "y": (0.6336, 0.7148),
                                    "z": (0.2850, 1.0470), "yaw": (0.4512, 0.9819)},
    "arducopter_onboard_excitation.bin": {"x": (0.7085, 0.9790), "y": (0.7126, 1.0150),
                                          "z": (0.5624, 1.2171), "yaw": (0.1999, 0.9984)},
    "arducopter_onboard_excitation.tlog": {"x": (0.7143, 0.9791), "y": (0.7184, 1.0150),
                                           "z": (0.5703, 1.2258), "yaw": (0.2551, 0.9986)},
}
#: deterministic on a fixed file: this only absorbs numerical drift (relative)
FIT_RTOL = 0.03
#: (onboard log, its flight's tlog) -> per axis the largest relative difference (onboard -
#: tlog) / tlog of (tau, gain) the docs state (the measured one rounded up)
AGREE: dict[tuple[str, str], dict[str, tuple[float, float]]] = {
    # PX4 logs its setpoint at 5 and 10 Hz: the onboard log's input is late, its tau shorter
    ("px4_onboard_excitation.ulg", "px4_onboard_excitation.tlog"): {
        "x": (0.14, 0.02), "y": (0.09, 0.01), "z": (0.21, 0.03), "yaw": (0.04, 0.01)},
    # one GUIP per setpoint: x, y, z agree; the yaw input is ArduCopter's shaped heading target
    ("arducopter_onboard_excitation.bin", "arducopter_onboard_excitation.tlog"): {
        "x": (0.01, 0.01), "y": (0.01, 0.01), "z": (0.02, 0.01), "yaw": (0.23, 0.01)},
}


def _fits(name: str) -> dict[str, AxisFit]:
    got = fit_flights([read_any(FIX / name)], list(AXES))
    assert all(isinstance(got[ax], AxisFit) for ax in AXES), got
    return got  # type: ignore[return-value]


def test_provenance_and_size() -> None:
    prov = tomllib.loads((FIX / "PROVENANCE.toml").read_text())["onboard_logs"]
    assert set(prov) == {"px4_onboard_excitation", "arducopter_onboard_excitation"}
    for name, entry in prov.items():
        for key in ("autopilot", "commit", "date", "command", "pulled", "trim"):
            assert entry[key], (name, key)
        for f in entry["files"]:
            size = (FIX / f).stat().st_size
            assert size < MAX_FIXTURE_BYTES, f"{f}: {size} B"
    assert sniff(ULG) is LogKind.ULOG and sniff(BIN) is LogKind.DATAFLASH


@pytest.mark.parametrize("name", sorted(FITS))
def test_each_log_gives_the_documented_fit(name: str) -> None:
    got = _fits(name)
    for ax, (tau, gain) in FITS[name].items():
        assert got[ax].tau_s == pytest.approx(tau, rel=FIT_RTOL), (ax, got[ax].tau_s)
        assert got[ax].gain == pytest.approx(gain, rel=FIT_RTOL), (ax, got[ax].gain)


@pytest.mark.parametrize(("onboard", "tlog"), sorted(AGREE))
def test_the_tlog_and_the_onboard_log_of_one_flight_agree(onboard: str, tlog: str) -> None:
    a, b = _fits(onboard), _fits(tlog)
    for ax, (d_tau, d_gain) in AGREE[(onboard, tlog)].items():
        assert abs(a[ax].tau_s / b[ax].tau_s - 1) <= d_tau, (ax, a[ax].tau_s, b[ax].tau_s)
        assert abs(a[ax].gain / b[ax].gain - 1) <= d_gain, (ax, a[ax].gain, b[ax].gain)


def _identify(path: Path) -> tuple[int, str]:
    res = CliRunner().invoke(app, ["identify", str(path)])
    assert res.exception is None or isinstance(res.exception, SystemExit), res.output
    return res.exit_code, res.output


@pytest.mark.parametrize("src", [ULG, BIN], ids=["ulog", "dataflash"])
def test_a_real_log_cut_or_damaged(src: Path, tmp_path: Path) -> None:
    data = src.read_bytes()
    cases = {
        # cut inside the definitions: no data at all
        "head": (data[:3000], 2, "no "),
        # cut mid-flight: what is there is used (the first half holds the x and y excitation)
        "half": (data[: len(data) // 2], 0, "usable"),
        # 8 kB of zeros in the middle: skipped, said in one line, the rest used
        "zeros": (data[: len(data) // 2] + bytes(8192) + data[len(data) // 2 + 8192:],
                  0, "damaged"),
        "empty": (b"", 2, "empty file"),
    }
    for case, (blob, code, says) in cases.items():
        f = tmp_path / f"{case}{src.suffix}"
        f.write_bytes(blob)
        got, out = _identify(f)
        assert got == code and says in out, (case, got, out)
        assert "bad header" not in out, (case, out[:500])  # DFReader's per-byte chatter
        assert len(out.splitlines()) < 30, (case, out[:500])
