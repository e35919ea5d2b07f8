"""Shared pytest fixtures (each helper appends; keep it small)."""

import pytest

from sitl_mock.testing import sitl_mock  # noqa: F401  (fixture: a running sitl-mock process)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Loop-in-the-mock tests (marker ``integration``) run real processes against each other
    in scaled time on a 2-core machine; a CPU stall of the whole machine (seen: 0.4 s) can
    starve one of them past a protocol timeout. Those tests get up to 2 reruns, which the
    summary line reports ("N rerun"); unit and property tests get none."""
    for item in items:
        if item.get_closest_marker("integration") is not None:
            item.add_marker(pytest.mark.flaky(reruns=2, reruns_delay=1))
