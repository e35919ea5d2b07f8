"""Import direction of the mock: ``sitl_mock`` imports only ``controller`` and ``mavcommon`` of the
repo (never ``gcs``), parsed from the source, so a lazy import inside a function counts too."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
REPO_PACKAGES = {"controller", "mavcommon", "sitl_mock", "gcs", "study", "tests"}
ALLOWED = {"controller", "mavcommon", "sitl_mock"}


def _repo_imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        else:
            continue
        found |= {n.split(".")[0] for n in names if n.split(".")[0] in REPO_PACKAGES}
    return found


@pytest.mark.parametrize("path", sorted((ROOT / "sitl_mock").glob("*.py")), ids=lambda p: p.name)
def test_sitl_mock_imports_only_controller_and_mavcommon(path: Path):
    assert _repo_imports(path) <= ALLOWED, f"{path.name} imports {_repo_imports(path) - ALLOWED}"


def test_the_checker_sees_lazy_imports(tmp_path: Path):
    p = tmp_path / "m.py"
    p.write_text("def f():\n    from gcs.mission import load_mission\n    import study.x\n")
    assert _repo_imports(p) == {"gcs", "study"}


def test_only_tests_use_the_test_helpers():
    """Product code reaches the launcher through ``sitl_mock.launcher``, not the test module."""
    offenders = []
    for pkg in ("gcs", "controller", "mavcommon", "sitl_mock", "study"):
        for path in (ROOT / pkg).rglob("*.py") if (ROOT / pkg).is_dir() else []:
            if path.name == "testing.py" and path.parent.name == "sitl_mock":
                continue
            tree = ast.parse(path.read_text(encoding="utf-8"))
            for node in ast.walk(tree):
                mods = ([a.name for a in node.names] if isinstance(node, ast.Import)
                        else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
                if isinstance(node, ast.ImportFrom) and node.module == "sitl_mock":
                    mods += [f"sitl_mock.{a.name}" for a in node.names]
                if any(m == "sitl_mock.testing" for m in mods):
                    offenders.append(str(path.relative_to(ROOT)))
    assert not offenders, offenders
