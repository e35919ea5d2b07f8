"""The launcher's split start (spawn_mock, wait_started, stop_mock): a real mock process on
free loopback ports, awaited after the caller did its own start-up."""

from __future__ import annotations

import pytest

from sitl_mock.launcher import MockStartError, running_mock, spawn_mock, stop_mock


def test_a_spawned_mock_is_awaited_later_and_stopped() -> None:
    handle = spawn_mock(speed=1)
    try:
        assert handle.alive()  # returned at once, while the process starts
        handle.wait_started(timeout=15.0)
        assert handle.alive() and handle.hb_sock is None
        handle.wait_started()  # a second wait returns at once
    finally:
        code = stop_mock(handle)
    assert not handle.alive() and code is not None
    assert handle.stderr_file.closed
    stop_mock(handle)  # stopping twice is harmless


def test_a_mock_that_exits_at_start_up_is_named_with_its_stderr(tmp_path) -> None:
    handle = spawn_mock(autopilot="nope", log=str(tmp_path / "mock"))
    try:
        with pytest.raises(MockStartError) as err:
            handle.wait_started(timeout=15.0)
        text = str(err.value)
        assert "exited with code 2" in text and "\n" not in text  # one line says why
        assert "its stderr ends: " in text and "nope" in text
        assert not handle.alive()
    finally:
        stop_mock(handle)


def test_running_mock_stops_the_process_on_exit() -> None:
    with running_mock(speed=1) as mock:
        assert mock.alive()
    assert not mock.alive()
    assert mock.stderr_file.closed
