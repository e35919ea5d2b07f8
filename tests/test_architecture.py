"""The import rules of docs/architecture.md, parsed from the source (a lazy import inside a
function counts as much as one at the top), so a change that runs against the grain fails here
instead of in a reviewer's head.

Layers, low to high: ``controller`` and ``mavcommon`` (nothing of the repo) <- ``sitl_mock``
(controller, mavcommon) and ``study`` (controller) <- ``gcs`` (controller, mavcommon, the mock's
product launcher ``sitl_mock.launcher``; the study only from the CLI) <- ``campaign``. Inside
``gcs``: the link and autopilot modules know nothing of the engine, the engine nothing of the UI,
and no module but the CLI imports a sub-command module. Only ``tests/`` and
``sitl_mock/testing.py`` use the test helpers in ``sitl_mock.testing``.

No import circles: the imports made when a module is loaded (module level, outside
``if TYPE_CHECKING:``, function bodies excluded) form no cycle among the project's modules.
The CLI modules are derived, not listed: ``gcs/cli.py``, the command modules its
``_COMMAND_MODULES`` registers, and their helpers (a module a command module imports that
uses the CLI framework, e.g. ``gcs.flight_options``). Every other module is a library module
and imports no CLI framework.

Imports go at module level; one inside a function carries its reason (``# lazy: <reason>``
beside it or in the comment lines above; docs/architecture.md says which reasons hold).
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TOP = ("controller", "mavcommon", "sitl_mock", "study", "gcs", "campaign")


def imported_modules(path: Path) -> set[str]:
    """Every absolute module name ``path`` imports (``from a.b import c`` gives a.b and a.b.c);
    relative imports are resolved against the file's package; a module-level list named
    ``_COMMAND_MODULES`` (gcs/cli.py's importlib registrations) counts as imports too."""
    rel = path.relative_to(ROOT).with_suffix("")
    package = list(rel.parts[:-1])
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            found.add(mod)
            found |= {f"{mod}.{a.name}" for a in node.names}
        elif isinstance(node, ast.AnnAssign | ast.Assign):
            targets = [node.target] if isinstance(node, ast.AnnAssign) else node.targets
            names = {t.id for t in targets if isinstance(t, ast.Name)}
            if "_COMMAND_MODULES" in names and isinstance(node.value, ast.List):
                found |= {e.value for e in node.value.elts if isinstance(e, ast.Constant)}
    return found


def product_files() -> list[Path]:
    return sorted(p for pkg in TOP if (ROOT / pkg).is_dir() for p in (ROOT / pkg).rglob("*.py"))


def _module(path: Path) -> str:
    return ".".join(path.relative_to(ROOT).with_suffix("").parts)


def _modules() -> dict[str, Path]:
    """Every product module by dotted name (a package by its own name: ``gcs.link``)."""
    out = {}
    for p in product_files():
        name = _module(p)
        out[name.removesuffix(".__init__")] = p
    return out


def command_modules() -> list[str]:
    """The command modules ``gcs/cli.py`` registers (its ``_COMMAND_MODULES`` list)."""
    cli = ROOT / "gcs" / "cli.py"
    if not cli.is_file():
        return []
    for node in ast.parse(cli.read_text(encoding="utf-8")).body:
        targets = [node.target] if isinstance(node, ast.AnnAssign) else getattr(
            node, "targets", [])
        if any(isinstance(t, ast.Name) and t.id == "_COMMAND_MODULES" for t in targets):
            assert isinstance(node.value, ast.List)
            return [e.value for e in node.value.elts if isinstance(e, ast.Constant)]
    return []


CLI_FRAMEWORKS = ("typer", "click")


def cli_modules() -> set[str]:
    """``gcs.cli``, the command modules it registers and their helpers: a product module a
    command module imports (lazily or not) that itself uses the CLI framework."""
    mods = _modules()
    commands = set(command_modules())
    out = {"gcs.cli"} | commands
    for name in commands:
        if name not in mods:
            continue
        for dep in imported_modules(mods[name]):
            if dep in mods and dep not in out and any(
                m.split(".")[0] in CLI_FRAMEWORKS for m in imported_modules(mods[dep])
            ):
                out.add(dep)
    return out


_CLI_CACHE: dict[Path, set[str]] = {}


def _is_cli(mod: str) -> bool:
    if ROOT not in _CLI_CACHE:
        _CLI_CACHE[ROOT] = cli_modules()
    return mod in _CLI_CACHE[ROOT]


def violations(path: Path) -> list[str]:
    """The rules broken by the imports of one product file (empty: none)."""
    me = _module(path)
    top = me.split(".")[0]
    out = []
    for mod in imported_modules(path):
        head = mod.split(".")[0]
        if mod == "sitl_mock.testing" or mod.startswith("sitl_mock.testing."):
            if me != "sitl_mock.testing":
                out.append(f"{me} imports the test helper {mod}")
            continue
        if head not in TOP or head == top and top != "gcs":
            continue
        allowed = {
            "controller": set(),
            "mavcommon": set(),
            "sitl_mock": {"controller", "mavcommon"},
            "study": {"controller"},
            "gcs": {"controller", "mavcommon", "gcs", "sitl_mock", "study", "campaign"},
            "campaign": {"controller", "mavcommon", "gcs", "study", "sitl_mock"},
        }[top]
        if head not in allowed:
            out.append(f"{me} imports {mod}")
            continue
        if head == "sitl_mock" and top != "sitl_mock" and not mod.startswith("sitl_mock.launcher"):
            out.append(f"{me} imports {mod} (only sitl_mock.launcher is product API)")
        if _is_cli(mod) and not _is_cli(me):
            out.append(f"{me} imports the sub-command module {mod}")
        if top != "gcs":
            continue
        if head in ("study", "campaign") and me != "gcs.cli":
            out.append(f"{me} imports {mod} (only the CLI registers that command)")
        if me.startswith(("gcs.link", "gcs.autopilot")) and mod.startswith(
            ("gcs.engine", "gcs.tui", "gcs.plan", "gcs.record")
        ):
            out.append(f"{me} (link layer) imports {mod}")
        if me.startswith("gcs.engine") and mod.startswith("gcs.tui"):
            out.append(f"{me} (engine) imports the UI {mod}")
    return out


@pytest.mark.parametrize("path", product_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_imports_follow_the_layers(path: Path):
    assert violations(path) == []


def test_the_checker_catches_each_kind_of_violation(tmp_path: Path, monkeypatch):
    """Each rule, broken on purpose in a scratch tree, is reported (lazy imports included)."""
    monkeypatch.setattr(__import__(__name__), "ROOT", tmp_path)
    cases = {
        "controller/a.py": "def f():\n    from gcs.mission import load_mission\n",
        "mavcommon/b.py": "import controller.model\n",
        "sitl_mock/c.py": "from gcs import mission\n",
        "study/d.py": "import gcs.engine\n",
        "gcs/engine/e.py": "from gcs.tui import app\nfrom gcs.check_cmd import register\n",
        "gcs/link/f.py": "from gcs.engine import FlightSession\n",
        "gcs/g.py": "from sitl_mock.testing import running_mock\nimport sitl_mock.server\n",
        "gcs/h.py": "from study import bench\n",
        "gcs/j.py": "_COMMAND_MODULES: list[str] = ['campaign.cli']\n",
        "campaign/k.py": "from sitl_mock.server import MockServer\n",
        "sitl_mock/i.py": "from .testing import MavClient\n",
    }
    for rel, text in cases.items():
        p = tmp_path / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
        assert violations(p), rel
    ok = tmp_path / "gcs" / "engine" / "ok.py"
    ok.write_text("from controller import frames\nfrom gcs.link import VehicleLink\n"
                  "from sitl_mock.launcher import running_mock\n")
    assert violations(ok) == []


def test_the_cli_rule_knows_every_command_module():
    """Every module ``gcs/cli.py`` registers exists and is a CLI module; every module that
    declares a command (a top-level ``register(app)``) is registered; the helpers the command
    modules share (``gcs.flight_options``) are CLI modules too."""
    mods = _modules()
    commands = command_modules()
    assert commands, "gcs/cli.py registers no command module"
    assert [c for c in commands if c not in mods] == []
    declaring = set()
    for name, path in mods.items():
        for node in ast.parse(path.read_text(encoding="utf-8")).body:
            if (isinstance(node, ast.FunctionDef) and node.name == "register" and node.args.args
                    and node.args.args[0].arg == "app"):
                declaring.add(name)
    assert sorted(declaring - set(commands)) == [], "command modules gcs/cli.py does not register"
    for name in ("gcs.cli", "gcs.identify.cmd", "gcs.flight_options", "campaign.cli", "study.cmd",
                 "gcs.report_cmd", "gcs.run_cmd"):
        assert _is_cli(name), name
    for name in ("gcs.fleet.run", "gcs.report", "campaign.runner", "gcs.engine.session",
                 "gcs.run", "gcs.check", "gcs.fleet.console", "gcs.identify.run"):
        assert not _is_cli(name), name


def cli_framework_users() -> list[str]:
    """The product modules that import a CLI framework (typer, click) but are not CLI
    modules (:func:`cli_modules`): library modules the command line leaks into."""
    return sorted(
        name for name, path in _modules().items()
        if not _is_cli(name)
        and any(m.split(".")[0] in CLI_FRAMEWORKS for m in imported_modules(path))
    )


def test_library_modules_import_no_cli_framework():
    """A command is its command line over a library call (issue 22, item 4): typer and click
    stay in the CLI modules; a library module reports through :mod:`gcs.terminal` (exit
    codes, :class:`~gcs.terminal.BadInput`, echo) and can be called without a command line."""
    assert cli_framework_users() == []


def test_the_cli_framework_checker_catches_a_library_module(tmp_path: Path, monkeypatch):
    monkeypatch.setattr(__import__(__name__), "ROOT", tmp_path)
    _CLI_CACHE.clear()
    files = {
        "gcs/__init__.py": "",
        "gcs/cli.py": "_COMMAND_MODULES: list[str] = ['gcs.a_cmd']\n",
        "gcs/a_cmd.py": "import typer\nfrom gcs import lib\n\ndef register(app):\n    pass\n",
        "gcs/lib.py": "def f():\n    import click\n",
        "gcs/clean.py": "import rich\n",
    }
    for rel, text in files.items():
        p = tmp_path / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    try:
        # gcs.lib uses click and a command module imports it: a CLI helper, allowed
        assert cli_framework_users() == []
        (tmp_path / "gcs/a_cmd.py").write_text("import typer\n\ndef register(app):\n    pass\n")
        _CLI_CACHE.clear()
        assert cli_framework_users() == ["gcs.lib"]
    finally:
        _CLI_CACHE.clear()


# ------------------------------------------------------------------ no import circles
def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _load_time_statements(body: list[ast.stmt]) -> Iterator[ast.stmt]:
    """The statements run when a module is loaded: module level, into if/try/with blocks and
    class bodies, but not into functions nor ``if TYPE_CHECKING:`` (its ``else`` runs)."""
    for node in body:
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            continue
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            yield from _load_time_statements(node.orelse)
            continue
        yield node
        for block in ("body", "orelse", "finalbody", "handlers"):
            sub = getattr(node, block, None)
            if isinstance(sub, list):
                yield from _load_time_statements(
                    [s for h in sub for s in h.body] if block == "handlers" else sub)


def load_time_imports(path: Path, modules: dict[str, Path]) -> set[str]:
    """The product modules loading ``path`` loads: ``import a.b``, ``from a import b`` (a.b if
    it is a module, else a), relative ones (``from . import x``) resolved, and the packages
    above each that ``path`` is not inside of (importing a.b.c runs a/__init__ and
    a/b/__init__)."""
    me = _module(path).removesuffix(".__init__")
    package = me.split(".") if path.name == "__init__.py" else me.split(".")[:-1]
    found: set[str] = set()
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    for node in _load_time_statements(tree.body):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name in modules}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            for a in node.names:
                if f"{mod}.{a.name}" in modules:
                    found.add(f"{mod}.{a.name}")
                elif mod in modules:
                    found.add(mod)
    mine = {".".join(me.split(".")[:i]) for i in range(1, me.count(".") + 2)}
    for mod in list(found):
        parts = mod.split(".")
        found |= {p for i in range(1, len(parts))
                  if (p := ".".join(parts[:i])) in modules and p not in mine}
    found.discard(me)
    return found


def import_cycles() -> list[list[str]]:
    """Every import circle among the product modules at load time (strongly connected
    components of more than one module, each sorted), found by Tarjan's algorithm."""
    modules = _modules()
    graph = {m: sorted(load_time_imports(p, modules)) for m, p in modules.items()}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(cycles)


def test_no_import_circles():
    """No two product modules need each other to load (a circle means neither can be read, or
    imported, on its own; issue 22): the shared piece belongs in one of them or below both,
    and an import needed only for annotations goes under ``if TYPE_CHECKING:``."""
    assert import_cycles() == []


def test_the_cycle_checker_catches_each_kind(tmp_path: Path, monkeypatch):
    """Circles through ``import``, ``from . import``, ``from pkg import submodule`` and a
    package's ``__init__`` are found; ``if TYPE_CHECKING:`` and function-level imports are
    not load-time imports."""
    monkeypatch.setattr(__import__(__name__), "ROOT", tmp_path)
    files = {
        "controller/__init__.py": "",
        "controller/a.py": "import controller.b\n",
        "controller/b.py": "from . import a\n",
        "mavcommon/__init__.py": "",
        "mavcommon/c.py": "from mavcommon import d\n",
        "mavcommon/d.py": "try:\n    from mavcommon.c import X\nexcept ImportError:\n    X = 1\n",
        "study/__init__.py": "from study.e import E\n",
        "study/e.py": "E = 1\n",
        "study/f.py": "from study.e import E\n",
        "gcs/__init__.py": "",
        "gcs/sub/__init__.py": "from gcs.sub.g import G\n",
        "gcs/sub/g.py": "from gcs.h import H\nG = 1\n",
        "gcs/h.py": "from gcs.sub import G\nH = 1\n",
        "campaign/__init__.py": "",
        "campaign/i.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                         "    from campaign.j import J\n",
        "campaign/j.py": "from campaign.i import I\ndef f():\n    from campaign.k import K\n",
        "campaign/k.py": "from campaign.j import J\n",
    }
    for rel, text in files.items():
        p = tmp_path / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    assert import_cycles() == [
        ["controller.a", "controller.b"],
        ["gcs.h", "gcs.sub", "gcs.sub.g"],
        ["mavcommon.c", "mavcommon.d"],
    ]


# ------------------------------------------------------------------ function-level imports
LAZY_TAG = "# lazy:"


def function_level_imports(tree: ast.Module) -> Iterator[tuple[ast.stmt, list[ast.stmt]]]:
    """Every ``import`` run inside a function (nested functions and classes included), with
    the statement list it sits in."""
    def walk(node: ast.AST, in_function: bool) -> Iterator[tuple[ast.stmt, list[ast.stmt]]]:
        inside = in_function or isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef)
        for field in ("body", "orelse", "finalbody", "handlers", "cases"):
            block = getattr(node, field, None)
            if not isinstance(block, list):
                continue
            for stmt in block:
                if inside and isinstance(stmt, ast.Import | ast.ImportFrom):
                    yield stmt, block
                yield from walk(stmt, inside)

    yield from walk(tree, False)


def unexplained_lazy_imports(path: Path) -> list[str]:
    """``file:line`` of each function-level import in ``path`` without a reason: a
    ``# lazy: <reason>`` comment on one of its lines or in the comment lines directly above
    it (a reason may go on over several comment lines), or, for the second and later imports
    of a run of consecutive imports (blank and comment lines between them allowed), on the
    first of the run."""
    text = path.read_text(encoding="utf-8")
    lines = text.splitlines()
    tree = ast.parse(text, filename=str(path))
    rel = path.relative_to(ROOT)

    def tagged(first: int, last: int) -> bool:  # 1-based line numbers, inclusive
        return any(LAZY_TAG in lines[i - 1] for i in range(max(first, 1), last + 1))

    covered: dict[int, bool] = {}
    out = []
    for stmt, block in function_level_imports(tree):
        end = stmt.end_lineno or stmt.lineno
        above = stmt.lineno - 1
        while above >= 1 and lines[above - 1].strip().startswith("#"):
            above -= 1
        ok = tagged(stmt.lineno, end) or any(
            lines[i - 1].strip().startswith(LAZY_TAG) for i in range(above + 1, stmt.lineno))
        i = block.index(stmt)
        if not ok and i > 0 and isinstance(prev := block[i - 1], ast.Import | ast.ImportFrom):
            gap = lines[(prev.end_lineno or prev.lineno):stmt.lineno - 1]
            ok = covered.get(id(prev), False) and all(
                not g.strip() or g.strip().startswith("#") for g in gap)
        covered[id(stmt)] = ok
        if not ok:
            out.append(f"{rel}:{stmt.lineno}")
    return out


def test_every_function_level_import_gives_its_reason():
    """Imports go at module level (issue 22, item 2); one inside a function stays there only
    for a reason written beside it (``# lazy: <reason>``): an optional or heavy dependency,
    the CLI's start-up, a child process that must not pay for it (docs/architecture.md)."""
    assert [loc for p in product_files() for loc in unexplained_lazy_imports(p)] == []


def test_the_lazy_import_checker_catches_a_missing_reason(tmp_path: Path, monkeypatch):
    monkeypatch.setattr(__import__(__name__), "ROOT", tmp_path)
    p = tmp_path / "gcs" / "a.py"
    p.parent.mkdir(parents=True)
    p.write_text(
        "import json\n\n\n"
        "def f():\n"
        "    # lazy: matplotlib is heavy\n"
        "    import matplotlib\n"
        "\n"
        "    from matplotlib import pyplot\n"
        "    x = 1\n"
        "    import numpy\n"  # 10: after a statement, not covered by the run above
        "    import ray  # lazy: optional extra\n"
        "\n"
        "\n"
        "class C:\n"
        "    def m(self):\n"
        "        if True:\n"
        "            from rich import box\n"  # 17: nested in a method's if-block
        "        # a comment, not a reason\n"
        "        import csv\n"  # 19
        "\n"
        "    import typing\n"  # class body: runs at load time, not a function import
        "\n"
        "\n"
        "def g():\n"
        "    def h():\n"
        "        from ray import (  # lazy: optional\n"
        "            get,\n"
        "        )\n"
        "        from ray import put\n"
        "    return h\n"
        "\n"
        "\n"
        "def k():\n"
        "    # lazy: a reason that goes on\n"
        "    # over two comment lines\n"
        "    import scipy\n"
        "    # lazy: a reason for the statement below, not for the import after it\n"
        "    y = 2\n"
        "    import pandas\n"  # 39
    )
    assert unexplained_lazy_imports(p) == [
        "gcs/a.py:10", "gcs/a.py:17", "gcs/a.py:19", "gcs/a.py:39"]


# ------------------------------------------------------------------ autopilot-agnostic engine
#: names that belong to one autopilot's module, never to the engine
AUTOPILOT_NAMES = (
    "MODE_OFFBOARD",
    "MODE_HOLD",
    "MODE_LAND",
    "px4_custom_mode",
    "px4_mode_name",
    "copter_mode_name",
    "COPTER_MODES",
    "MAV_AUTOPILOT_PX4",
    "MAV_AUTOPILOT_ARDUPILOTMEGA",
    "PX4",
    "ARDUPILOT",
)


def _mode_names() -> set[str]:
    """Every mode name of every registered autopilot (PX4's main/sub modes, Copter's)."""
    from gcs.autopilot import registered
    from mavcommon import ardupilot, px4

    names = set(ardupilot.COPTER_MODES.values()) | set(px4.PX4_MAIN_MODES.values())
    names |= {f"AUTO.{s}" for s in px4.PX4_AUTO_SUB_MODES.values()}
    for ap in registered():
        names |= {ap.external_name, ap.hold_name, ap.land_name}
    return names


def autopilot_specifics(path: Path) -> list[str]:
    """What in one engine file tests or names a particular autopilot (empty: nothing):
    imports of an autopilot's own module or mode table, its constants, comparisons involving
    an autopilot id or ``custom_mode``, masks of ``custom_mode``, and string literals (outside
    docstrings) that are an autopilot's mode name."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    out: list[str] = []
    for mod in imported_modules(path):
        if mod.startswith(
            ("mavcommon.px4", "mavcommon.ardupilot", "gcs.autopilot.px4", "gcs.autopilot.ardupilot")
        ):
            out.append(f"imports {mod}")
    docstrings = {
        id(n.body[0].value)
        for n in ast.walk(tree)
        if isinstance(n, (ast.Module, ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef))
        and n.body
        and isinstance(n.body[0], ast.Expr)
        and isinstance(n.body[0].value, ast.Constant)
    }
    modes = _mode_names()

    def mentions(node: ast.AST, words: tuple[str, ...]) -> bool:
        for n in ast.walk(node):
            name = getattr(n, "id", None) or getattr(n, "attr", None) or ""
            if any(w in name for w in words):
                return True
        return False

    for node in ast.walk(tree):
        if isinstance(node, (ast.Name, ast.Attribute)):
            name = node.id if isinstance(node, ast.Name) else node.attr
            if name in AUTOPILOT_NAMES:
                out.append(f"line {node.lineno}: {name}")
        elif isinstance(node, ast.alias) and node.name in AUTOPILOT_NAMES:
            out.append(f"imports {node.name}")
        elif isinstance(node, ast.Compare) and mentions(
            node, ("autopilot", "MAV_AUTOPILOT", "custom_mode")
        ):
            out.append(f"line {node.lineno}: compares an autopilot id or custom_mode")
        elif (
            isinstance(node, ast.BinOp)
            and isinstance(node.op, ast.BitAnd)
            and mentions(node, ("custom_mode",))
        ):
            out.append(f"line {node.lineno}: masks custom_mode")
        elif (
            isinstance(node, ast.Constant)
            and isinstance(node.value, str)
            and id(node) not in docstrings
            and node.value in modes
        ):
            out.append(f"line {node.lineno}: mode name {node.value!r}")
    return out


ENGINE_FILES = sorted((ROOT / "gcs" / "engine").glob("*.py"))


@pytest.mark.parametrize("path", ENGINE_FILES, ids=lambda p: p.name)
def test_the_engine_names_no_autopilot(path: Path):
    """Everything that differs between autopilots lives in gcs/autopilot/: the engine calls
    the same operations on all of them and tests none (issue 11)."""
    assert autopilot_specifics(path) == []


def test_the_autopilot_checker_catches_each_kind(tmp_path: Path, monkeypatch):
    monkeypatch.setattr(__import__(__name__), "ROOT", tmp_path)
    cases = {
        "a.py": "from mavcommon.px4 import MODE_HOLD\n",
        "b.py": "def f(st):\n    return st.autopilot == 3\n",
        "c.py": "def f(st):\n    return st.custom_mode & 0xFFFF0000\n",
        "d.py": "def f(link):\n    link.mode_name = 'AUTO.LOITER'\n",
        "e.py": "from gcs.autopilot import PX4\n",
        "f.py": "import gcs.autopilot.ardupilot\n",
        "g.py": "def f(s):\n    return s.mode == 'BRAKE'\n",
    }
    for rel, text in cases.items():
        p = tmp_path / "gcs" / "engine" / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
        assert autopilot_specifics(p), rel
    ok = tmp_path / "gcs" / "engine" / "ok.py"
    ok.write_text(
        '"""Docstrings may say AUTO.LOITER."""\nfrom gcs.autopilot import autopilot_for\n\n'
        "def f(link, st):\n    ap = link.autopilot\n    return ap.in_external(st.custom_mode)\n"
    )
    assert autopilot_specifics(ok) == []


def test_the_cli_imports_no_engine_until_a_command_runs():
    """`gcs --help` (and every command's declaration) imports no numeric, MAVLink or plotting
    stack: command modules import their library when the command runs (start-up cost is a
    benchmark, docs/lockstep.md; this is its structural cause)."""
    import subprocess
    import sys

    heavy = ["numpy", "scipy", "casadi", "matplotlib", "pymavlink", "pydantic", "ray",
             "textual", "controller", "sitl_mock"]
    code = ("import sys, gcs.cli; "
            f"print(','.join(m for m in {heavy!r} if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60, cwd=Path(__file__).resolve().parents[1])
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "", f"gcs.cli imports {out.stdout.strip()}"


def test_refused_input_exits_before_the_engine_loads(tmp_path: Path):
    """`gcs check` and `gcs run` read the mission before the planner, the engine and CasADi
    are imported (their ``# lazy:`` reasons): an invalid file is refused without them."""
    import subprocess
    import sys

    bad = tmp_path / "bad.toml"
    bad.write_text('name = "bad"\n[vehicle]\ntau = 3\n', encoding="utf-8")
    heavy = ["casadi", "controller.nmpc", "gcs.engine", "gcs.plan", "rich"]
    code = (
        "import sys\n"
        "from pathlib import Path\n"
        "from gcs.check import check\n"
        "from gcs.run import RunRequest, run\n"
        "from gcs.terminal import BadInput\n"
        "from gcs.web.flags import WebFlags\n"
        f"bad = Path({str(bad)!r})\n"
        "calls = (lambda: check(bad), lambda: run(RunRequest(bad, WebFlags(), headless=True)))\n"
        "for call in calls:\n"
        "    try:\n"
        "        call()\n"
        "    except BadInput:\n"
        "        pass\n"
        "    else:\n"
        "        raise SystemExit('not refused')\n"
        f"print(','.join(m for m in {heavy!r} if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "", f"loaded before the refusal: {out.stdout.strip()}"
