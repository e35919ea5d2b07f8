"""`gcs --help` and `gcs X --help` read as prose: each command's summary in the Commands list
is one line on an 80-column terminal and says what the command does; no help paragraph keeps
the source's hard line breaks."""

from __future__ import annotations

import re

import pytest
import typer.main
from typer.testing import CliRunner

from gcs.cli import SUMMARY_MAX, app, reflow_help

#: A word each command's summary must contain (what it does).
DOES = {
    "check": "validate",
    "fly": "terminal",
    "run": "fly",
    "report": "report",
    "reproduce": "paper",
    "bench": "benchmark",
    "identify": "fit",
    "campaign": "campaign",
    "import": "planner",
    "export": "qgroundcontrol",
    "params": "parameters",
    "logs": "log",
    "serve": "read-only",
    "mission": "mission",
    "soak": "back to back",
}


def commands_panel(width: int) -> list[str]:
    res = CliRunner().invoke(app, ["--help"], env={"COLUMNS": str(width), "TERM": "dumb"},
                             terminal_width=width)  # CliRunner forces 80 columns otherwise
    assert res.exit_code == 0, res.output
    lines = res.output.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("Commands:"))
    end = next((i for i in range(start + 1, len(lines)) if not lines[i].strip()), len(lines))
    return [line[2:] if line.startswith("  ") else line for line in lines[start + 1 : end]]


def test_every_summary_is_one_line_at_80_columns() -> None:
    rows = commands_panel(80)
    names = [row.split()[0] for row in rows if row and not row.startswith(" ")]
    assert sorted(names) == sorted(DOES), rows
    assert len(rows) == len(DOES), "a summary wraps onto a second line:\n" + "\n".join(rows)
    for row in rows:
        name, summary = row.split(None, 1)
        assert DOES[name] in summary.lower(), row
        assert summary.rstrip().endswith((".", ")")), row  # a whole sentence, not cut off


def test_summaries_and_help_paragraphs_have_no_hard_breaks() -> None:
    group = typer.main.get_group(app)
    assert set(group.commands) == set(DOES)
    for name, cmd in group.commands.items():
        assert cmd.short_help and "\n" not in cmd.short_help, name
        assert len(cmd.short_help) <= SUMMARY_MAX, (name, cmd.short_help)
        assert cmd.help, name
        for para in cmd.help.split("\n\n"):
            assert "\n" not in para or para.startswith("\b"), (name, para)


@pytest.mark.parametrize("name", sorted(DOES))
def test_command_help_renders_its_first_paragraph_as_prose(name: str) -> None:
    """At 200 columns each rendered description line ends where the terminal wrapped it, i.e.
    no line of the description is a fragment ending mid-sentence far from the edge while the
    next starts lower-case."""
    res = CliRunner().invoke(app, [name, "--help"], env={"COLUMNS": "200", "TERM": "dumb"},
                             terminal_width=200)
    assert res.exit_code == 0, res.output
    lines = res.output.splitlines()
    start = next(i for i, line in enumerate(lines) if line.lstrip().startswith("Usage:")) + 1
    desc = []
    for line in lines[start:]:
        if line.startswith(("Arguments:", "Options:", "Commands:")):
            break
        desc.append(line.strip())
    text = [d for d in desc if d]
    assert text, res.output
    for a, b in zip(text, text[1:], strict=False):
        # a break inside a sentence: the first line is short and the next goes on lower-case
        assert not (len(a) < 150 and re.match(r"[a-z(]", b)), (a, b)


def test_reflow_joins_lines_and_keeps_paragraphs() -> None:
    text = """First line
        goes on here.

        Second
        paragraph."""
    assert reflow_help(text) == "First line goes on here.\n\nSecond paragraph."
    assert reflow_help("\b\nkeep\nthis") == "\b\nkeep\nthis"
