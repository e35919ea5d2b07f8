"""`gcs` command line: each sub-command lives in its own module and registers itself here."""

from __future__ import annotations

import importlib

import typer

app = typer.Typer(
    name="gcs",
    help="NMPC ground station for quadrotors over MAVLink (PX4 / ArduPilot / bundled sitl-mock).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


@app.callback()
def _root() -> None:
    """NMPC ground station for quadrotors over MAVLink. Positions are local ENU metres from home."""


#: Modules that define `register(app)`; one line per sub-command module.
_COMMAND_MODULES: list[str] = [
    "gcs.check_cmd",
    "gcs.fly_cmd",
    "gcs.run_cmd",
    "gcs.report",
    # the offline study (its own package; gcs -> study, never the reverse)
    "study.reproduce",
    "study.bench",
    "gcs.identify.cmd",
    "campaign.cli",
]

for _name in _COMMAND_MODULES:
    importlib.import_module(_name).register(app)


def main() -> None:
    """Console-script entry point."""
    app()


if __name__ == "__main__":
    main()
