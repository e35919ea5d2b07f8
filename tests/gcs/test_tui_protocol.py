"""The TUI's child-process protocol (gcs.tui.protocol) over a real socket pair, the framing the
TUI uses (multiprocessing Connection on each end of ``socket.socketpair()``): request/reply,
replies matched out of order, errors coming back as CommandRefused, unknown commands and wrong
arity rejected by the server, a closed peer detected on both sides. No mock, no child process.
Also: both sides of the session come from the one command table."""

from __future__ import annotations

import inspect
import socket
import threading
import time
from collections.abc import Iterator
from multiprocessing.connection import Connection
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

from gcs.tui.local import LocalSession
from gcs.tui.protocol import (
    PEER_GONE,
    Command,
    CommandInterrupted,
    CommandRefused,
    RpcClient,
    RpcServer,
    add_proxies,
    command_table,
)
from gcs.tui.session import COMMANDS, Session, SessionAdapter, SessionConfig

WAIT_S = 5.0

TABLE = (
    Command("echo", "value back", params=("value",), returns=True),
    Command("fail", "raises ValueError"),
    Command("refuse", "raises CommandRefused"),
    Command("interrupted", "raises CommandInterrupted (by the operator)"),
    Command("blocked", "waits for the test's release event", returns=True),
    Command("fire", "returns a value the spec says is not returned"),
)


class Target:
    def __init__(self) -> None:
        self.release = threading.Event()
        self.entered = threading.Event()

    def echo(self, value: Any) -> Any:
        return value

    def fail(self) -> None:
        raise ValueError("boom")

    def refuse(self) -> None:
        raise CommandRefused("not now: press c first")

    def interrupted(self) -> None:
        raise CommandInterrupted("takeoff interrupted: operator land (landed)", True)

    def blocked(self) -> str:
        self.entered.set()
        assert self.release.wait(WAIT_S)
        return "released"

    def fire(self) -> str:
        return "not for the caller"


class Pair(SimpleNamespace):
    client: RpcClient
    server: RpcServer
    target: Target
    pushes: list[tuple[Any, ...]]
    peer_closed: threading.Event
    server_conn: Connection
    client_conn: Connection


@pytest.fixture
def pair() -> Iterator[Pair]:
    a, b = socket.socketpair()
    client_conn, server_conn = Connection(a.detach()), Connection(b.detach())
    target = Target()
    pushes: list[tuple[Any, ...]] = []
    peer_closed = threading.Event()
    blocked_replied = threading.Event()
    stop = threading.Event()
    server = RpcServer(
        server_conn, TABLE, target, on_peer_closed=peer_closed.set,
        before_reply=lambda: server.send(("snap", "state after the command")),
        after_reply=lambda name: blocked_replied.set() if name == "blocked" else None,
    )
    serving = threading.Thread(target=server.serve, args=(stop,), daemon=True)
    serving.start()
    client = RpcClient(client_conn, TABLE, on_push=pushes.append)
    client.start()
    yield Pair(client=client, server=server, target=target, pushes=pushes,
               peer_closed=peer_closed, server_conn=server_conn, client_conn=client_conn)
    # every thread of this pair is done with its descriptors before the next test reuses them
    target.release.set()
    if target.entered.is_set():
        assert blocked_replied.wait(WAIT_S)
    stop.set()
    client.close()
    assert client.gone.wait(WAIT_S)
    serving.join(WAIT_S)
    assert not serving.is_alive()
    server.close()


def test_request_reply_round_trip(pair: Pair) -> None:
    value = {"a": [1, 2.5, None], "b": ("x", b"\x00\xff")}
    assert pair.client.call("echo", value, timeout_s=WAIT_S) == value
    # returns=False: the caller gets None whatever the target returned
    assert pair.client.call("fire", timeout_s=WAIT_S) is None
    # before_reply pushed the state before each reply, so it has arrived by now
    assert pair.pushes.count(("snap", "state after the command")) == 2


def test_replies_are_matched_out_of_order(pair: Pair) -> None:
    results: dict[str, Any] = {}

    def slow() -> None:
        results["blocked"] = pair.client.call("blocked", timeout_s=WAIT_S)

    t = threading.Thread(target=slow)
    t.start()
    assert pair.target.entered.wait(WAIT_S)
    # a second request is answered while the first is still running on the server
    assert pair.client.call("echo", 42, timeout_s=WAIT_S) == 42
    assert "blocked" not in results
    pair.target.release.set()
    t.join(WAIT_S)
    assert results["blocked"] == "released"


def test_an_exception_in_the_server_comes_back_as_an_error(pair: Pair) -> None:
    with pytest.raises(CommandRefused, match=r"^fail: ValueError: boom$"):
        pair.client.call("fail", timeout_s=WAIT_S)
    with pytest.raises(CommandRefused, match=r"^not now: press c first$"):
        pair.client.call("refuse", timeout_s=WAIT_S)
    # the connection is still usable afterwards
    assert pair.client.call("echo", "ok", timeout_s=WAIT_S) == "ok"


def test_an_interrupted_command_comes_back_as_such_with_who_interrupted_it(pair: Pair) -> None:
    with pytest.raises(CommandInterrupted, match=r"^takeoff interrupted: operator land") as info:
        pair.client.call("interrupted", timeout_s=WAIT_S)
    assert info.value.by_operator is True
    assert isinstance(info.value, CommandRefused)  # callers that only know refusals still work


def test_unknown_command_and_wrong_arity_are_rejected_by_the_server() -> None:
    a, b = socket.socketpair()
    raw, server_conn = Connection(a.detach()), Connection(b.detach())
    target = Target()
    server = RpcServer(server_conn, TABLE, target, on_peer_closed=lambda: None)
    threading.Thread(target=server.serve, daemon=True).start()
    try:
        raw.send(("call", 7, "__init__", ()))  # a real attribute of the target, not a command
        raw.send(("call", 8, "echo", ()))
        raw.send(("call", 9, "echo", (1, 2)))
        replies = {}
        for _ in range(3):
            assert raw.poll(WAIT_S)
            kind, rid, ok, value = raw.recv()
            replies[rid] = (kind, ok, value)
        assert replies[7][:2] == ("result", False)
        assert isinstance(replies[7][2], CommandRefused)
        assert str(replies[7][2]) == "unknown command '__init__'"
        for rid in (8, 9):
            assert replies[rid][1] is False
            assert str(replies[rid][2]).startswith("echo: takes 1 argument(s)")
    finally:
        raw.close()
        server_conn.close()


def test_the_client_refuses_a_command_outside_its_table(pair: Pair) -> None:
    with pytest.raises(CommandRefused, match="unknown command 'shutdown_now'"):
        pair.client.call("shutdown_now", timeout_s=WAIT_S)


def test_a_closed_server_fails_pending_and_later_calls(pair: Pair) -> None:
    errors: list[BaseException] = []

    def pending() -> None:
        try:
            pair.client.call("blocked", timeout_s=WAIT_S)
        except CommandRefused as exc:
            errors.append(exc)

    t = threading.Thread(target=pending)
    t.start()
    assert pair.target.entered.wait(WAIT_S)
    pair.server.close()  # as when the child process exits
    assert pair.client.gone.wait(WAIT_S)
    t.join(WAIT_S)
    assert [str(e) for e in errors] == [PEER_GONE]
    with pytest.raises(CommandRefused, match=PEER_GONE):
        pair.client.call("echo", 1, timeout_s=WAIT_S)


def test_a_closed_client_is_seen_by_the_server(pair: Pair) -> None:
    assert not pair.peer_closed.is_set()
    pair.client.close()
    assert pair.peer_closed.wait(WAIT_S)


def test_no_reply_in_time_is_an_error(pair: Pair) -> None:
    t0 = time.monotonic()
    with pytest.raises(CommandRefused, match="no answer from the flight session in 0.2 s"):
        pair.client.call("blocked", timeout_s=0.2)
    assert time.monotonic() - t0 < WAIT_S


def test_generated_proxies_call_through_the_table(pair: Pair) -> None:
    @add_proxies(TABLE)
    class Proxy:
        def __init__(self, client: RpcClient) -> None:
            self.client = client

        def _command(self, name: str, *args: Any) -> Any:
            return self.client.call(name, *args, timeout_s=WAIT_S)

    p: Any = Proxy(pair.client)
    assert p.echo([3]) == [3]
    assert p.fire() is None
    assert Proxy.echo.__doc__ == "value back"
    with pytest.raises(CommandRefused, match="fail: ValueError: boom"):
        p.fail()
    assert p.echo(value="by name") == "by name"  # the app passes some arguments by keyword
    with pytest.raises(TypeError, match=r"echo\(\) takes 1 argument"):
        p.echo()
    with pytest.raises(TypeError, match=r"unexpected valu"):
        p.echo(valu=1)
    with pytest.raises(TypeError, match=r"echo\(\) takes 1 argument"):
        p.echo(1, value=2)


def test_command_table_rejects_duplicates() -> None:
    with pytest.raises(ValueError, match="duplicate command 'a'"):
        command_table([Command("a", ""), Command("a", "")])


# -- the session's two sides come from COMMANDS ------------------------------------------------


def test_both_session_sides_implement_the_command_table() -> None:
    names = {c.name for c in COMMANDS}
    protocol_methods = {n for n, v in vars(Session).items()
                        if callable(v) and not n.startswith("_")}
    # the app's Session protocol = the table + the latest view + where its messages go
    assert protocol_methods == names | {"view", "listen"}
    for spec in COMMANDS:
        local = inspect.signature(getattr(LocalSession, spec.name))
        assert tuple(local.parameters)[1:] == spec.params, spec.name
        assert callable(getattr(SessionAdapter, spec.name)), spec.name
    assert not hasattr(LocalSession, "view")  # the child never renders


def test_session_config_round_trips_through_json(tmp_path: Path) -> None:
    mission = SimpleNamespace(name="m", path=str(tmp_path / "m.toml"))
    cfg = SessionConfig.create(mission, url=None, signing_key=tmp_path / "k", speed=2,
                               run_dir=tmp_path / "run")
    assert cfg.owns_vehicle and cfg.speed == 2.0 and cfg.run_dir.is_absolute()
    assert SessionConfig.from_json(cfg.to_json()) == cfg
    other = SessionConfig.create(mission, url="udpin://127.0.0.1:14550", run_dir=tmp_path)
    assert not other.owns_vehicle and other.signing_key is None
    assert SessionConfig.from_json(other.to_json()) == other
