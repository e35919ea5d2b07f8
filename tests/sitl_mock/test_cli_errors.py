"""Bad ``sitl-mock`` options: exit 2 and ONE line on stderr naming the option (no usage block);
:func:`sitl_mock.launcher.check_options` gives the same verdict without starting a process."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from sitl_mock.launcher import check_options

ROOT = Path(__file__).resolve().parents[2]

BAD = [
    (["--sped", "2"], {"sped": "2"}, "--sped"),
    (["--speed", "x"], {"speed": "x"}, "--speed"),
    (["--loss", "2"], {"loss": "2"}, "--loss"),
    (["--blackout", "5"], {"blackout": "5"}, "--blackout"),
    (["--blackout", "5:-1"], {"blackout": "5:-1"}, "--blackout"),
    (["--wind", "1,2"], {"wind": "1,2"}, "--wind"),
    (["--plant", "nope"], {"plant": "nope"}, "--plant"),
    (["--autopilot", "apm"], {"autopilot": "apm"}, "--autopilot"),
    (["--plant", "px4", "--mismatch", "0.2"], {"plant": "px4", "mismatch": "0.2"}, "--mismatch"),
    (["--plant", "px4", "--plant-param", "wn_q=3"], {"plant": "px4", "plant_param": "wn_q=3"},
     "wn_q"),
]


@pytest.mark.parametrize(("argv", "_opts", "named"), BAD)
def test_bad_option_is_one_line_exit_2(argv: list[str], _opts: dict, named: str) -> None:
    res = subprocess.run([sys.executable, "-m", "sitl_mock", *argv, "--duration", "0.1"],
                         cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith("sitl-mock: error: ") and named in lines[0], lines[0]


@pytest.mark.parametrize(("_argv", "opts", "named"), BAD)
def test_check_options_refuses_the_same(_argv: list[str], opts: dict, named: str) -> None:
    with pytest.raises(ValueError) as ei:
        check_options(**opts)
    assert named in str(ei.value) and "\n" not in str(ei.value)


def test_check_options_accepts_what_the_mock_flies() -> None:
    check_options(autopilot="ardupilot", prearm_s="2", plant="px4", plant_param=["delay=0.1"],
                  wind="1,0,0", loss="0.1", seed="3")
