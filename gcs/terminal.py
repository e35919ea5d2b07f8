"""What the library behind a `gcs` command gives back to the terminal: :class:`ExitCode`,
the process exit status every command maps its result to; :class:`BadInput`, the one-line
refusal of a bad file or option (exit 2; raised before anything is started, armed or flown);
:func:`echo`, a report line as the command line prints it.

Light on purpose: the command modules import it when `gcs --help` runs."""

from __future__ import annotations

import sys
from enum import IntEnum


class ExitCode(IntEnum):
    """The exit status of `gcs run`, `gcs check`, `gcs identify` and the fleet commands."""

    OK = 0
    """The command did what was asked (a flight: completed within its limits)."""
    FAILED = 1
    """It ran and failed: a flight aborted or failed, every requested axis refused."""
    BAD_INPUT = 2
    """A file or option is invalid, or a plan is refused: nothing was started or armed."""


class BadInput(Exception):  # noqa: N818 - a refusal of input, named as the user reads it
    """A refused file or option. ``str(exc)`` is the whole line printed on stderr (its
    ``error: ...`` or ``invalid mission: ...`` prefix included); the command exits 2."""


def echo(text: object = "", *, err: bool = False) -> None:
    """One line on stdout (``err``: stderr), flushed at once (as click's echo does, so that
    stdout and stderr lines keep their order on one terminal)."""
    print(text, file=sys.stderr if err else sys.stdout, flush=True)
