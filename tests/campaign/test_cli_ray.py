"""Ray is the optional ``campaign`` extra (issue 22, item 7): the station installs and flies
without it, ``make venv`` still installs it, and ``gcs campaign`` without it says in one line
how to install it (exit 2)."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

from campaign.cli import RAY_MISSING

ROOT = Path(__file__).resolve().parents[2]

#: ``gcs campaign SPEC`` in a Python where ``import ray`` fails (sys.modules entry None)
WITHOUT_RAY = (
    "import sys; sys.modules['ray'] = None; "
    "sys.argv = ['gcs', 'campaign', {spec!r}, '--quiet']; "
    "from gcs.cli import main; main()"
)


def test_campaign_without_ray_says_how_to_install_it(tmp_path: Path) -> None:
    spec = ROOT / "campaigns" / "mock_small.toml"
    out = subprocess.run([sys.executable, "-c", WITHOUT_RAY.format(spec=str(spec))],
                         capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert out.returncode == 2, out.stderr
    assert out.stderr.strip().splitlines() == [RAY_MISSING]
    assert "pip install 'nmpc-gcs[campaign]'" in RAY_MISSING
    assert out.stdout == ""
    assert not (tmp_path / "runs").exists()  # nothing started


def test_the_other_commands_do_not_need_ray() -> None:
    code = ("import sys; sys.modules['ray'] = None; sys.argv = ['gcs', '--help']; "
            "from gcs.cli import main; main()")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert "campaign" in out.stdout


def test_ray_is_the_campaign_extra_and_make_venv_installs_it() -> None:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    assert not [d for d in project["dependencies"] if d.split(">")[0].strip() == "ray"]
    assert any(d.startswith("ray") for d in project["optional-dependencies"]["campaign"])
    make = (ROOT / "Makefile").read_text(encoding="utf-8")
    install = [ln for ln in make.splitlines() if "pip install" in ln and "-e '." in ln]
    assert install and all("campaign" in ln for ln in install), install
