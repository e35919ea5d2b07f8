"""The README and docs/ stay true: links resolve, the README stays short, and the commands the
pages show are run where they are quick and checked where they are not.

Which pages: ``README.md`` and every ``docs/*.md``.

* **Links.** Every relative link or image (``[text](path)``, ``![alt](path)``, outside code
  blocks) names an existing file, relative to the page; an anchor (``page.md#heading`` or
  ``#heading``) names a heading of that page (GitHub's slugs).
* **README.** At most 250 lines; it keeps the two set-up commands ``make demo`` and
  ``make test`` literally; its architecture tree names only directories that exist and every
  package (top level and ``gcs/*``). ``docs/index.md`` links every page in ``docs/``, and
  ``docs/dependencies.md`` gives a reason for every package in ``pyproject.toml``.
* **Commands.** The README shows an example of every ``gcs`` command and of ``sitl-mock``.
  A command is a line starting with ``gcs`` or ``sitl-mock`` in a `````sh`` block
  (what follows ``#`` is a comment), or a ``$ `` line in a `````console`` block, whose other
  lines are its expected output (``...`` skips).

  The rule for what is **run** (with the venv's ``gcs`` and ``sitl-mock``, cwd the repo root,
  60 s timeout each) is explicit, by shape, not by a marker in the page:

  - ``gcs --help``, ``gcs COMMAND --help``, ``sitl-mock --help``;
  - ``gcs check PATH`` and ``gcs check PATH --strict`` where PATH is a file path (no
    placeholder): these plan and check without flying, ~3 s each.

  In a `````sh`` block a run command must exit 0; in a `````console`` block every expected line
  must appear in its output (those examples show refusals). Every other command (``gcs fly``,
  ``gcs run``, ``gcs identify``, ``gcs bench``, ``gcs reproduce``, ``gcs campaign``,
  ``gcs report``, ``sitl-mock`` with options) flies, starts a vehicle or takes long, and is
  **not run**; it is checked instead: ``gcs COMMAND`` must be one of the commands of
  ``gcs.cli.app`` and every ``--option`` it shows one of that command's options (read in
  process from the typer/click command: no process per command); a ``sitl-mock`` option must
  appear in ``sitl-mock --help``. The run set is kept small: at most ``MAX_RUNS`` distinct
  commands (about 3 s each, two at a time: ~10-25 s on two shared cores); a page that shows more
  quick commands raises it deliberately.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import sys
import time
import tomllib
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = ROOT / "docs"
PAGES = [README, *sorted(DOCS.glob("*.md"))]
MAX_README_LINES = 250
MAX_RUNS = 12
TIMEOUT_S = 60


def rel(path: Path) -> str:
    return str(path.relative_to(ROOT))


# ---------------------------------------------------------------- markdown parsing


def prose_lines(text: str) -> list[tuple[int, str]]:
    """(line number, line) outside fenced code blocks."""
    out, fence = [], False
    for n, line in enumerate(text.splitlines(), 1):
        if line.lstrip().startswith("```"):
            fence = not fence
            continue
        if not fence:
            out.append((n, line))
    return out


def blocks(text: str) -> list[tuple[str, int, list[str]]]:
    """Fenced code blocks: (language, line number of the first content line, lines)."""
    found, lang, start, body = [], None, 0, []
    for n, line in enumerate(text.splitlines(), 1):
        stripped = line.strip()
        if stripped.startswith("```"):
            if lang is None:
                lang, start, body = stripped[3:].strip() or "text", n + 1, []
            else:
                found.append((lang, start, body))
                lang = None
        elif lang is not None:
            body.append(line)
    return found


LINK = re.compile(r"!?\[(?:[^\]\[]|\[[^\]]*\])*\]\(([^)\s]+)\)")


def links(path: Path) -> list[tuple[int, str]]:
    """(line, target) of every markdown link and image outside code."""
    found = []
    for n, line in prose_lines(path.read_text(encoding="utf-8")):
        for m in LINK.finditer(line):
            found.append((n, m.group(1)))
    return found


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, markup and punctuation dropped (hyphens and
    underscores kept), spaces to hyphens."""
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", heading.strip().lower())
    text = text.replace("`", "").replace("*", "")
    text = "".join(c for c in text if c.isalnum() or c in " -_")
    return text.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    seen: dict[str, int] = {}
    out = set()
    for _n, line in prose_lines(path.read_text(encoding="utf-8")):
        m = re.match(r"#{1,6} (.*)", line)
        if not m:
            continue
        base = slug(m.group(1))
        k = seen.get(base, 0)
        seen[base] = k + 1
        out.add(base if k == 0 else f"{base}-{k}")
    return out


# ---------------------------------------------------------------- links and the README


def all_links() -> list[tuple[Path, int, str]]:
    return [
        (page, n, target)
        for page in PAGES
        for n, target in links(page)
        if not re.match(r"[a-z]+:", target)  # http:, https:, mailto:
    ]


@pytest.mark.parametrize(
    ("page", "line", "target"),
    all_links(),
    ids=[f"{rel(p)}:{n}:{t}" for p, n, t in all_links()],
)
def test_relative_link_points_to_an_existing_file(page: Path, line: int, target: str) -> None:
    file_part, _, anchor = target.partition("#")
    dest = (page.parent / file_part).resolve() if file_part else page
    assert dest.exists(), f"{rel(page)}:{line}: {target} -> {dest} does not exist"
    if anchor and dest.suffix == ".md":
        assert anchor in anchors(dest), (
            f"{rel(page)}:{line}: {target}: no heading with anchor #{anchor} in {rel(dest)}"
        )


def test_the_link_checker_sees_links() -> None:
    """The checker itself: links in prose are found, those in code blocks and code spans are not
    taken for more than they are, and slugs follow GitHub's rule."""
    assert len(all_links()) > 50
    assert slug("`gcs check MISSION [--strict]`") == "gcs-check-mission---strict"
    assert slug("ArduCopter dialect (`--autopilot ardupilot`)") == (
        "arducopter-dialect---autopilot-ardupilot"
    )
    assert slug("Phase 2: the pieces wired into the station (issue 16)") == (
        "phase-2-the-pieces-wired-into-the-station-issue-16"
    )


def test_readme_is_at_most_250_lines_and_keeps_the_two_setup_commands() -> None:
    text = README.read_text(encoding="utf-8")
    n = len(text.splitlines())
    assert n <= MAX_README_LINES, (
        f"README.md has {n} lines (at most {MAX_README_LINES}): move a topic to docs/"
    )
    starts = [line.split("#")[0].strip() for line in text.splitlines()]
    assert "make demo" in starts and "make test" in starts


def test_docs_index_lists_every_page() -> None:
    index = DOCS / "index.md"
    listed = {
        (index.parent / t.partition("#")[0]).resolve()
        for _n, t in links(index)
        if t.endswith(".md")
    }
    missing = [
        rel(p) for p in sorted(DOCS.glob("*.md")) if p != index and p.resolve() not in listed
    ]
    assert not missing, f"docs/index.md does not link {missing}"


def readme_tree() -> list[str]:
    """Directory paths named in the README's architecture tree: a top-level row's first column
    (``gcs/``, or ``missions/ fleets/ campaigns/``) and, indented by two under a single
    directory, its sub-directories (``  engine/`` -> ``gcs/engine``); deeper rows continue a
    description."""
    section = README.read_text(encoding="utf-8").split("## Architecture", 1)[1]
    _lang, _start, body = blocks(section)[0]
    dirs, parent = [], ""
    for line in body:
        indent = len(line) - len(line.lstrip())
        first = re.split(r"\s{2,}", line.strip(), maxsplit=1)[0]
        names = re.findall(r"(?:^|\s)([a-z_]+)/(?=\s|$)", first)
        if indent == 0:
            dirs += names
            parent = names[0] if len(names) == 1 else ""
        elif indent == 2 and parent:
            dirs += [f"{parent}/{name}" for name in names]
    return dirs


def packages() -> list[str]:
    top = [p.parent.name for p in ROOT.glob("*/__init__.py")]
    sub = [f"gcs/{p.parent.name}" for p in (ROOT / "gcs").glob("*/__init__.py")]
    return sorted(top + sub)


def test_readme_architecture_tree_matches_the_package_tree() -> None:
    named = readme_tree()
    assert "gcs/fleet" in named and "gcs/engine" in named, named
    gone = [d for d in named if not (ROOT / d).is_dir()]
    assert not gone, f"README's architecture names directories that do not exist: {gone}"
    left_out = [p for p in packages() if p not in named]
    assert not left_out, f"README's architecture tree leaves out {left_out}"


def test_every_dependency_has_its_reason_in_docs_dependencies() -> None:
    """docs/dependencies.md's table names every package of pyproject.toml (core and extras)."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    wanted = list(project["dependencies"])
    for extra in project.get("optional-dependencies", {}).values():
        wanted += extra
    names = {re.split(r"[<>=!~\[; ]", req, maxsplit=1)[0].lower() for req in wanted}
    names -= {"nmpc-gcs"}  # an extra that pulls in another extra of the project itself
    table = (DOCS / "dependencies.md").read_text(encoding="utf-8")
    first_column = " ".join(
        line.split("|")[1] for line in table.splitlines() if line.startswith("| ")
    ).lower()
    listed = set(re.findall(r"[a-z0-9][a-z0-9_.-]*", first_column))
    missing = sorted(names - listed)
    assert not missing, f"docs/dependencies.md gives no reason for {missing}"


# ---------------------------------------------------------------- commands


@dataclass
class Shown:
    """One command a page shows."""

    page: Path
    line: int
    argv: list[str]
    console: bool = False
    expected: list[str] = field(default_factory=list)

    @property
    def where(self) -> str:
        return f"{rel(self.page)}:{self.line}"


def parse_command(text: str) -> list[str] | None:
    try:
        argv = shlex.split(text, comments=True)
    except ValueError:
        return None
    return argv if argv and argv[0] in ("gcs", "sitl-mock") else None


def shown_commands() -> list[Shown]:
    found = []
    for page in PAGES:
        for lang, start, body in blocks(page.read_text(encoding="utf-8")):
            if lang == "sh":
                for i, line in enumerate(body):
                    argv = parse_command(line) if not line[:1].isspace() else None
                    if argv:
                        found.append(Shown(page, start + i, argv))
            elif lang == "console":
                current = None
                for i, line in enumerate(body):
                    if line.startswith("$ "):
                        argv = parse_command(line[2:])
                        current = Shown(page, start + i, argv, console=True) if argv else None
                        if current:
                            found.append(current)
                    elif current and line.strip() and line.strip() != "...":
                        current.expected.append(line.strip())
    return found


PLACEHOLDER = re.compile(r"[<>\[\]{}]|\.\.\.|^[A-Z_]+$|[A-Z]{3,}")


def is_quick(argv: list[str]) -> bool:
    """The rule of the module docstring."""
    if argv in (["gcs", "--help"], ["sitl-mock", "--help"]):
        return True
    if len(argv) == 3 and argv[0] == "gcs" and argv[2] == "--help":
        return True
    if argv[:2] == ["gcs", "check"] and len(argv) in (3, 4):
        path, opts = argv[2], argv[3:]
        return opts in ([], ["--strict"]) and not PLACEHOLDER.search(path) and "." in path
    return False


SHOWN = shown_commands()
QUICK = [c for c in SHOWN if is_quick(c.argv)]
NOT_RUN = [c for c in SHOWN if not is_quick(c.argv)]


def binary(name: str) -> str:
    """The venv's script beside the running interpreter, else the one on PATH."""
    here = Path(sys.executable).parent / name
    found = str(here) if here.exists() else shutil.which(name)
    assert found, f"{name} is not installed (make venv)"
    return found


@dataclass
class Ran:
    returncode: int
    output: str
    seconds: float


def run(argv: tuple[str, ...]) -> Ran:
    env = dict(os.environ, COLUMNS="200", TERM="dumb", NO_COLOR="1")
    t0 = time.monotonic()
    proc = subprocess.run(
        [binary(argv[0]), *argv[1:]],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
    )
    return Ran(proc.returncode, proc.stdout + proc.stderr, time.monotonic() - t0)


SITL_HELP = ("sitl-mock", "--help")


def to_run() -> list[tuple[str, ...]]:
    wanted = {tuple(c.argv) for c in QUICK}
    if any(c.argv[0] == "sitl-mock" for c in NOT_RUN):
        wanted.add(SITL_HELP)
    return sorted(wanted)


@pytest.fixture(scope="module")
def ran() -> dict[tuple[str, ...], Ran]:
    """Every distinct command the rule runs, two at a time (two cores)."""
    todo = to_run()
    with ThreadPoolExecutor(max_workers=2) as pool:
        return dict(zip(todo, pool.map(run, todo), strict=True))


def test_the_run_set_stays_small() -> None:
    todo = to_run()
    assert len(QUICK) >= 5, [c.where for c in QUICK]  # the parser still finds the examples
    assert len(todo) <= MAX_RUNS, f"{len(todo)} commands to run (at most {MAX_RUNS}): {todo}"


@pytest.mark.parametrize("shown", QUICK, ids=[f"{c.where}:{' '.join(c.argv)}" for c in QUICK])
def test_quick_command_shown_in_docs_runs(shown: Shown, ran: dict) -> None:
    result = ran[tuple(shown.argv)]
    if shown.console:
        flat = " ".join(result.output.split())
        for line in shown.expected:
            assert " ".join(line.split()) in flat, (
                f"{shown.where}: `{' '.join(shown.argv)}` no longer prints\n{line}\n"
                f"it printed:\n{result.output}"
            )
    else:
        assert result.returncode == 0, (
            f"{shown.where}: `{' '.join(shown.argv)}` exited {result.returncode}:\n{result.output}"
        )


def gcs_options() -> dict[str, set[str]]:
    """Each ``gcs`` command's option names, from the click command typer builds."""
    import typer.main

    from gcs.cli import app

    group = typer.main.get_group(app)
    return {
        name: {opt for param in cmd.params for opt in (*param.opts, *param.secondary_opts)}
        for name, cmd in group.commands.items()
    }


def options(argv: list[str]) -> list[str]:
    found = []
    for token in argv[1:]:
        m = re.match(r"\[?(--[a-z][a-z0-9-]*)", token)
        if m:
            found.append(m.group(1))
    return found


def test_readme_shows_an_example_of_every_command() -> None:
    in_readme = {tuple(c.argv[:2]) for c in SHOWN if c.page == README}
    missing = [f"gcs {name}" for name in sorted(gcs_options()) if ("gcs", name) not in in_readme]
    if not any(c.page == README and c.argv[0] == "sitl-mock" for c in SHOWN):
        missing.append("sitl-mock")
    assert not missing, f"README.md's Commands block has no example of {missing}"


@pytest.mark.parametrize(
    "shown", NOT_RUN, ids=[f"{c.where}:{' '.join(c.argv[:2])}" for c in NOT_RUN]
)
def test_command_not_run_names_a_real_command_and_real_options(shown: Shown, ran: dict) -> None:
    line = " ".join(shown.argv)
    if shown.argv[0] == "gcs":
        commands = gcs_options()
        assert len(shown.argv) > 1 and shown.argv[1] in commands, (
            f"{shown.where}: `{line}`: not a gcs command (those are {sorted(commands)})"
        )
        known = commands[shown.argv[1]]
        for opt in options(shown.argv):
            assert opt in known, (
                f"{shown.where}: `{line}`: {opt} is not an option of `gcs {shown.argv[1]}`"
            )
    else:
        helped = ran[SITL_HELP]
        assert helped.returncode == 0, helped.output
        for opt in options(shown.argv):
            assert re.search(rf"(?<![\w-]){re.escape(opt)}(?![\w-])", helped.output), (
                f"{shown.where}: `{line}`: {opt} is not in `sitl-mock --help`"
            )
