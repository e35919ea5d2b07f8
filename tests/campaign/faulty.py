"""Test-only trial bodies for the runner tests (never on the product path): one trial's
worker process dies, one hangs; the others run the real trial."""

from __future__ import annotations

import os
import time
from typing import Any

from campaign.trial import TrialTask, run_trial


def crash_and_hang(task: TrialTask) -> dict[str, Any]:
    """Trial number 1: the worker process exits hard (as a segfault would); number 2: hangs;
    the rest: the real trial."""
    if task.trial_id.endswith("-00001"):
        os._exit(17)
    if task.trial_id.endswith("-00002"):
        time.sleep(3600)
    return run_trial(task)
