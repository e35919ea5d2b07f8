"""`gcs` command line: each sub-command lives in its own module and registers itself here."""

from __future__ import annotations

import importlib
import inspect
import re

import typer

app = typer.Typer(
    name="gcs",
    help="NMPC ground station for quadrotors over MAVLink (PX4 / ArduPilot / bundled sitl-mock).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    # click's plain help and errors: rich's formatter costs 0.3-0.5 s of imports per command;
    # the help wraps at the terminal's width (click's default stops at 80 columns)
    rich_markup_mode=None,
    context_settings={"max_content_width": 200},
)


@app.callback()
def _root() -> None:
    """NMPC ground station for quadrotors over MAVLink. Positions are local ENU metres from home."""


#: Modules that define `register(app)`; one line per sub-command module.
_COMMAND_MODULES: list[str] = [
    "gcs.check_cmd",
    "gcs.fly_cmd",
    "gcs.run_cmd",
    "gcs.soak_cmd",
    "gcs.report_cmd",
    "gcs.web.cmd",
    "gcs.mission_import.cmd",
    "gcs.mission_import.vehicle_cmd",
    # the offline study (its own package; gcs -> study, never the reverse)
    "study.cmd",
    "gcs.identify.cmd",
    "gcs.params.cmd",
    "gcs.logs.cmd",
    "campaign.cli",
]

#: Widest one-line summary in `gcs --help` (fits the Commands panel of an 80-column terminal).
SUMMARY_MAX = 65


def reflow_help(text: str) -> str:
    """A docstring as help: each paragraph (blank-line separated) one line, so the terminal
    wraps it at its own width instead of at the source's line breaks. Paragraphs that start
    with ``\b`` (click's "keep as is" marker) are left alone."""
    paragraphs = inspect.cleandoc(text).split("\n\n")
    return "\n\n".join(
        p if p.startswith("\b") else re.sub(r"\s*\n\s*", " ", p.strip()) for p in paragraphs
    )


def _tidy_help(typer_app: typer.Typer) -> None:
    """Every sub-command's help reflowed (:func:`reflow_help`) and, where the command gives no
    ``short_help``, its first paragraph as the `gcs --help` summary."""
    for info in typer_app.registered_commands:
        text = info.help or inspect.getdoc(info.callback) or ""
        info.help = reflow_help(text)
        if not info.short_help:
            info.short_help = info.help.split("\n\n")[0]


for _name in _COMMAND_MODULES:
    importlib.import_module(_name).register(app)
_tidy_help(app)


def main() -> None:
    """Console-script entry point."""
    app()


if __name__ == "__main__":
    main()
