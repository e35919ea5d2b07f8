"""Request/reply protocol between the TUI and its flight-session child process, generated from
one command table (:data:`Command` specs), over a :class:`multiprocessing.connection.Connection`
on one end of a ``socket.socketpair()`` (length-prefixed pickle frames; both ends are this
program, started by it, never a network peer).

Frames:

* request (client -> server): ``("call", rid, name, args)``; ``rid`` an int unique per client;
* reply (server -> client): ``("result", rid, ok, value)``; ``ok`` False: ``value`` is a
  :class:`CommandRefused` (any exception raised by the command, or an unknown command / wrong
  number of arguments, becomes one, with a one-line message for the operator);
* push (server -> client, unsolicited): any other tuple, e.g. ``("snap", snapshot, url)``,
  ``("events", [...])``, handed to the client's ``on_push``.

The server runs each request on a thread of its own (operator commands block for seconds, the
mission for minutes), so replies may come back out of order; the client matches them by rid.
A closed peer is seen as EOF: the client fails every pending and later call with
:class:`CommandRefused`, the server calls its ``on_peer_closed``.
"""

from __future__ import annotations

import contextlib
import os
import socket
import threading
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

#: Message a pending or later call gets once the server end is gone.
PEER_GONE = "the flight session process has ended"


class CommandRefused(RuntimeError):
    """An operator command was not carried out; ``str()`` is one line for the operator."""


class CommandInterrupted(CommandRefused):
    """An operator command was cut short by an interrupt that has been carried out (a later
    operator command when ``by_operator``, else a safety action): an outcome, not a fault."""

    def __init__(self, text: str, by_operator: bool) -> None:
        super().__init__(text)
        self.by_operator = by_operator

    def __reduce__(self) -> tuple[Any, ...]:
        return (type(self), (str(self), self.by_operator))


@dataclass(frozen=True)
class Command:
    """One remote command: its ``name`` (the method called on the server's target), the names
    of its positional ``params``, whether the caller gets a value back (``returns``; else
    None), and its one-line contract (``doc``, the generated proxy's docstring)."""

    name: str
    doc: str
    params: tuple[str, ...] = ()
    returns: bool = False


def command_table(commands: Iterable[Command]) -> dict[str, Command]:
    """Name -> spec; raises ValueError on a duplicate name."""
    table: dict[str, Command] = {}
    for c in commands:
        if c.name in table:
            raise ValueError(f"duplicate command {c.name!r}")
        table[c.name] = c
    return table


def proxy_method(spec: Command) -> Callable[..., Any]:
    """A method ``self.<spec.name>(*args, **kwargs)`` (arguments by position or by the names in
    ``spec.params``) that forwards to ``self._command(name, *args)`` in ``params`` order and
    returns its value if ``spec.returns`` (else None)."""

    def method(self: Any, *args: Any, **kwargs: Any) -> Any:
        values = list(args)
        for name in spec.params[len(args):]:
            if name in kwargs:
                values.append(kwargs.pop(name))
        if kwargs or len(values) != len(spec.params):
            extra = f" (unexpected {', '.join(sorted(kwargs))})" if kwargs else ""
            raise TypeError(f"{spec.name}() takes {len(spec.params)} argument(s) "
                            f"({', '.join(spec.params) or 'none'}){extra}, "
                            f"got {len(args) + len(kwargs)}")
        value = self._command(spec.name, *values)
        return value if spec.returns else None

    method.__name__ = method.__qualname__ = spec.name
    method.__doc__ = spec.doc
    return method


def add_proxies(commands: Iterable[Command]) -> Callable[[type], type]:
    """Class decorator: one :func:`proxy_method` per command the class does not define itself
    (the class provides ``_command(name, *args)``)."""

    def decorate(cls: type) -> type:
        for spec in commands:
            if spec.name not in cls.__dict__:
                setattr(cls, spec.name, proxy_method(spec))
        return cls

    return decorate


def close_connection(conn: Any) -> None:
    """Shut the socket under ``conn`` down, then close it: the peer sees EOF and a thread of
    ours blocked in ``recv`` wakes up (a plain close of the descriptor does neither while that
    thread holds it)."""
    with contextlib.suppress(OSError, ValueError):
        fd = os.dup(conn.fileno())
        with socket.socket(fileno=fd) as sock:
            sock.shutdown(socket.SHUT_RDWR)
    with contextlib.suppress(OSError):
        conn.close()


class RpcClient:
    """The calling end. :meth:`start` runs the receive thread; :meth:`call` sends a request and
    blocks for its reply. ``on_push(msg)`` gets every push frame (on the receive thread);
    ``on_error(exc)`` an undecodable frame (the client then stops, as on EOF)."""

    def __init__(
        self,
        conn: Any,
        commands: Iterable[Command],
        on_push: Callable[[tuple[Any, ...]], None],
        on_error: Callable[[BaseException], None] | None = None,
    ) -> None:
        self._conn = conn
        self._table = command_table(commands)
        self._on_push = on_push
        self._on_error = on_error
        self._lock = threading.Lock()
        self._send_lock = threading.Lock()
        self._pending: dict[int, tuple[threading.Event, list[Any]]] = {}
        self._next_id = 0
        #: Set once the server end is closed (EOF) or a frame could not be decoded.
        self.gone = threading.Event()

    def start(self) -> None:
        threading.Thread(target=self._receive, name="gcs-session-rx", daemon=True).start()

    def _receive(self) -> None:
        try:
            while True:
                msg = self._conn.recv()
                if msg[0] == "result":
                    _, rid, ok, value = msg
                    with self._lock:
                        slot = self._pending.pop(rid, None)
                    if slot is not None:
                        slot[1].extend((ok, value))
                        slot[0].set()
                else:
                    self._on_push(msg)
        except (EOFError, OSError):
            pass
        except Exception as exc:  # noqa: BLE001 - an undecodable frame: say so, stop
            if self._on_error is not None:
                self._on_error(exc)
        finally:
            self.gone.set()
            with self._lock:
                pending, self._pending = self._pending, {}
            for done, out in pending.values():
                out.extend((False, CommandRefused(PEER_GONE)))
                done.set()

    def call(self, name: str, *args: Any, timeout_s: float | None = None) -> Any:
        """Run ``name(*args)`` on the server; its value, or raise :class:`CommandRefused`
        (its error, an unknown command, no reply in ``timeout_s`` wall seconds, peer gone)."""
        if name not in self._table:
            raise CommandRefused(f"unknown command {name!r}")
        if self.gone.is_set():
            raise CommandRefused(PEER_GONE)
        done, out = threading.Event(), []
        with self._lock:
            self._next_id += 1
            rid = self._next_id
            self._pending[rid] = (done, out)
        try:
            with self._send_lock:
                self._conn.send(("call", rid, name, tuple(args)))
        except (OSError, EOFError, ValueError):
            with self._lock:
                self._pending.pop(rid, None)
            raise CommandRefused(PEER_GONE) from None
        if not done.wait(timeout_s):
            with self._lock:
                self._pending.pop(rid, None)
            raise CommandRefused(f"{name}: no answer from the flight session in {timeout_s} s")
        ok, value = out
        if ok:
            return value
        raise value

    def close(self) -> None:
        """Close this end: the server sees EOF, the receive thread ends."""
        close_connection(self._conn)


class RpcServer:
    """The serving end: requests for the table's commands call ``target.<name>(*args)`` (or
    ``handlers[name](*args)``), each on its own thread, and reply with the value or the error.
    ``before_reply()`` runs after each command, before its reply is sent (e.g. to push the
    state the command left); ``after_reply(name)`` once the reply is sent. :meth:`send` is the
    thread-safe way to push frames; a failed send (peer gone) calls ``on_peer_closed`` like EOF
    does."""

    def __init__(
        self,
        conn: Any,
        commands: Iterable[Command],
        target: Any,
        on_peer_closed: Callable[[], None],
        handlers: Mapping[str, Callable[..., Any]] | None = None,
        before_reply: Callable[[], None] | None = None,
        after_reply: Callable[[str], None] | None = None,
    ) -> None:
        self._conn = conn
        self._table = command_table(commands)
        self._target = target
        self._handlers = dict(handlers or {})
        self._on_peer_closed = on_peer_closed
        self._before_reply = before_reply
        self._after_reply = after_reply
        self._send_lock = threading.Lock()

    @property
    def send_lock(self) -> threading.Lock:
        """Held while a frame is written (hold it to build a frame that must not be overtaken
        by an older one, then use :meth:`send_locked`)."""
        return self._send_lock

    def send(self, msg: tuple[Any, ...]) -> bool:
        """Send one frame; False (and ``on_peer_closed``) if the peer is gone. A frame that
        cannot be pickled raises (pickle's error), nothing is written."""
        with self._send_lock:
            return self.send_locked(msg)

    def send_locked(self, msg: tuple[Any, ...]) -> bool:
        """:meth:`send` with :attr:`send_lock` already held."""
        try:
            self._conn.send(msg)
            return True
        except (OSError, EOFError, ValueError):
            self._on_peer_closed()
            return False

    def close(self) -> None:
        """Close this end: the client sees EOF (its pending calls fail), :meth:`serve` ends."""
        close_connection(self._conn)

    def serve(self, stop: threading.Event | None = None) -> None:
        """Read requests until EOF (then ``on_peer_closed``) or ``stop`` is set."""
        while stop is None or not stop.is_set():
            try:
                msg = self._conn.recv()
            except (EOFError, OSError):
                self._on_peer_closed()
                return
            if isinstance(msg, tuple) and len(msg) == 4 and msg[0] == "call":
                _, rid, name, args = msg
                threading.Thread(target=self._run, args=(rid, name, tuple(args)),
                                 name=f"gcs-cmd-{name}", daemon=True).start()

    def _run(self, rid: int, name: str, args: tuple[Any, ...]) -> None:
        try:
            value = self._dispatch(name, args)
            reply: tuple[Any, ...] = ("result", rid, True, value)
        except BaseException as exc:  # noqa: BLE001 - every failure goes back to the caller
            if not isinstance(exc, CommandRefused):
                exc = CommandRefused(f"{name}: {type(exc).__name__}: {exc}")
            reply = ("result", rid, False, exc)
        if self._before_reply is not None:
            with contextlib.suppress(Exception):  # the reply matters more than the push
                self._before_reply()
        try:
            self.send(reply)
        except Exception as exc:  # noqa: BLE001 - an unpicklable value: the caller must know
            self.send(("result", rid, False,
                       CommandRefused(f"{name}: reply could not be sent: {exc!r}")))
        if self._after_reply is not None:
            self._after_reply(name)

    def _dispatch(self, name: str, args: tuple[Any, ...]) -> Any:
        spec = self._table.get(name)
        if spec is None:
            raise CommandRefused(f"unknown command {name!r}")
        if len(args) != len(spec.params):
            raise CommandRefused(f"{name}: takes {len(spec.params)} argument(s), got {len(args)}")
        fn = self._handlers.get(name) or getattr(self._target, name)
        value = fn(*args)
        return value if spec.returns else None
