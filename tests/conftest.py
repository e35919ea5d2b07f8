"""Shared pytest fixtures (each helper appends; keep it small)."""

from sitl_mock.testing import sitl_mock  # noqa: F401  (fixture: a running sitl-mock process)

