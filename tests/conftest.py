"""Shared pytest fixtures and settings (keep it small).

Hypothesis: on CI (``CI`` set, as ``.ci/run`` does) the property tests draw the same examples on
every run (``derandomize``), so a red CI names a real regression, never a new random draw; a
developer's local runs stay random and keep searching (a found case goes into the test as an
``@example``).
"""

import os

from hypothesis import settings

from sitl_mock.testing import sitl_mock  # noqa: F401  (fixture: a running sitl-mock process)

settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")
