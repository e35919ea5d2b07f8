"""The mock's own ``[vehicle]`` reader agrees with the ground station's mission loader.

The mock must not import ``gcs``; this test may, and checks both readers give the same model
(S, F, u_max) and take-off/land values on every bundled mission and on a few hand-written
tables, and that both refuse the same broken tables.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gcs.mission import MissionError, load_mission
from gcs.mission import load_vehicle as gcs_load_vehicle
from sitl_mock.cli import CliError, build_parser, config_from_args
from sitl_mock.mission_vehicle import VehicleFileError, read_mission_vehicle

ROOT = Path(__file__).resolve().parents[2]
BUNDLED = sorted((ROOT / "missions").glob("*.toml"))


def _same(mock_v, spec) -> None:
    np.testing.assert_allclose(mock_v.model.S, spec.model.S, rtol=0, atol=1e-12)
    np.testing.assert_allclose(mock_v.model.F, spec.model.F, rtol=0, atol=1e-12)
    np.testing.assert_allclose(mock_v.model.u_max, spec.model.u_max, rtol=0, atol=1e-12)
    assert mock_v.takeoff_altitude == pytest.approx(spec.takeoff_altitude, abs=1e-12)
    assert mock_v.takeoff_speed == pytest.approx(spec.takeoff_speed, abs=1e-12)
    assert mock_v.land_speed == pytest.approx(spec.land_speed, abs=1e-12)


def test_there_are_bundled_missions():
    assert len(BUNDLED) >= 5


@pytest.mark.parametrize("path", BUNDLED, ids=lambda p: p.name)
def test_agrees_with_mission_loader_on_bundled(path: Path):
    _same(read_mission_vehicle(path), load_mission(path).vehicle)


@pytest.mark.parametrize(
    "table",
    [
        "",
        "u_max = [1.0, 0.8, 0.5, 0.6]\ntakeoff_speed = 2.0\nland_speed = 0.4",
        "tau = [0.4, 0.6, 0.3, 0.25]\ngain = [1.1, 0.9, 1.0, 1.2]\ntakeoff_altitude = 3.0",
        "S = [-2.0, -2.0, -3.0, -5.0]\nF = [2.0, 2.0, 3.0, 5.0]\nu_max = 0.7",
        "S = [[-2.0, 0.1, 0, 0], [0, -2.0, 0, 0], [0, 0, -3.0, 0], [0, 0, 0, -5.0]]\n"
        "F = [[2.0, 0, 0, 0], [0, 2.0, 0, 0], [0, 0, 3.0, 0], [0, 0, 0, 5.0]]",
    ],
)
def test_agrees_with_mission_loader_on_tables(tmp_path: Path, table: str):
    p = tmp_path / "v.toml"
    p.write_text(f"[vehicle]\n{table}\n", encoding="utf-8")
    _same(read_mission_vehicle(p), gcs_load_vehicle(p))


@pytest.mark.parametrize(
    ("table", "key"),
    [
        ("tau = [0.5, 0.5, 0.3]", "vehicle.tau"),
        ("tau = [0.5, -0.5, 0.3, 0.2]", "vehicle.tau[1]"),
        ("u_max = 0", "vehicle.u_max"),
        ("u_max = [1, 1, 1, -1]", "vehicle.u_max[3]"),
        ("S = [-1, -1, -1, -1]", "vehicle.S"),
        ("S = [-1, -1, -1, -1]\nF = [1, 1, 1, 1]\ntau = [1, 1, 1, 1]", "vehicle.S"),
        ("takeoff_altitude = -1", "vehicle.takeoff_altitude"),
        ("land_speed = 'slow'", "vehicle.land_speed"),
        ("mass = 1.2", "vehicle.mass"),
    ],
)
def test_both_refuse_broken_tables(tmp_path: Path, table: str, key: str):
    p = tmp_path / "bad.toml"
    p.write_text(f"[vehicle]\n{table}\n", encoding="utf-8")
    with pytest.raises(VehicleFileError) as info:
        read_mission_vehicle(p)
    msg = str(info.value)
    assert "\n" not in msg and str(p) in msg and key in msg
    with pytest.raises(MissionError):
        gcs_load_vehicle(p)


def test_unreadable_and_garbled_files(tmp_path: Path):
    with pytest.raises(VehicleFileError, match="cannot read file"):
        read_mission_vehicle(tmp_path / "missing.toml")
    p = tmp_path / "garbled.toml"
    p.write_text("[vehicle\ntau = ", encoding="utf-8")
    with pytest.raises(VehicleFileError, match="invalid TOML"):
        read_mission_vehicle(p)


def test_cli_mission_option_uses_the_table(tmp_path: Path):
    p = tmp_path / "m.toml"
    p.write_text("[vehicle]\ntau = [0.4, 0.6, 0.3, 0.25]\nu_max = 0.8\n"
                 "takeoff_altitude = 2.0\nland_speed = 0.5\n", encoding="utf-8")
    cfg = config_from_args(build_parser().parse_args(["--mission", str(p)]))
    np.testing.assert_allclose(-1.0 / np.diag(cfg.model.S), [0.4, 0.6, 0.3, 0.25])
    np.testing.assert_allclose(cfg.model.u_max, [0.8] * 4)
    assert (cfg.takeoff_alt, cfg.takeoff_speed, cfg.land_speed) == (2.0, 1.0, 0.5)
    bad = tmp_path / "bad.toml"
    bad.write_text("[vehicle]\ngain = [1, 1]\n", encoding="utf-8")
    with pytest.raises(CliError, match=r"--mission: .*vehicle\.gain"):
        config_from_args(build_parser().parse_args(["--mission", str(bad)]))
