"""Loopback ports held bound from the moment the kernel assigns them until their user is
done: :class:`HeldUdpPort`, :func:`hold_udp_ports`, :class:`HeldTcpPort`.

Binding port 0, reading the number and closing the socket hands out a number nobody holds;
until its user binds it, any other process binding port 0 may be given the same number (two
mocks then talk to each other's ports). A held port is never free in between:

* bound without ``SO_REUSEADDR``, the kernel assigns a port no socket has bound, of any kind;
* then ``SO_REUSEADDR`` is set, so a listener that sets it too and binds the same host and
  port (pymavlink's ``udpin:HOST:PORT`` does, in this process or another) can bind beside it,
  while a socket without the option (every port-0 picker, every autobind on a first
  ``sendto``) is refused that port;
* :meth:`HeldUdpPort.park` connects the holder to its own address: a connected UDP socket
  matches only datagrams from its peer, so every datagram sent to the port goes to the
  listener bound beside it (with none bound, nowhere), never to the holder.

A TCP port is held the same way (:class:`HeldTcpPort`: bound, never listening): a server that
sets ``SO_REUSEADDR`` (uvicorn and asyncio do) binds and listens beside it, a port-0 bind
without the option is never given it.

What it does not stop: a UDP socket that sets ``SO_REUSEADDR`` and then binds port 0 may be
given a held port (Linux lets ``SO_REUSEADDR`` UDP sockets share a port); nothing in the
project binds so. A listener must bind the holder's address (``127.0.0.1``, not ``0.0.0.0``):
the kernel prefers the exact address, and the holder would win.
"""

from __future__ import annotations

import contextlib
import socket

__all__ = ["HeldTcpPort", "HeldUdpPort", "hold_udp_ports"]

#: the holder's receive buffer (bytes): it reads only start-up datagrams, if any
_HOLDER_RCVBUF = 64 * 1024


class HeldUdpPort:
    """One UDP port on ``host`` (an IPv4 address) the kernel assigned to a socket of ours.

    Until :meth:`park` the holder receives what is sent to the port (:attr:`sock`, blocking,
    e.g. to wait for a first frame); after it, nothing. :meth:`close` frees the port.
    """

    def __init__(self, host: str = "127.0.0.1") -> None:
        self.host = host
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _HOLDER_RCVBUF)
            self.sock.bind((host, 0))  # no SO_REUSEADDR yet: a port nobody holds
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        except OSError:
            self.sock.close()
            raise
        self.port: int = int(self.sock.getsockname()[1])
        self.parked = False

    def park(self) -> None:
        """Stop receiving (connected to its own address) and keep the port bound."""
        if not self.parked:
            self.sock.connect((self.host, self.port))
            self.parked = True

    def close(self) -> None:
        """Free the port (idempotent)."""
        with contextlib.suppress(OSError):
            self.sock.close()

    def __enter__(self) -> HeldUdpPort:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def hold_udp_ports(n: int, host: str = "127.0.0.1") -> list[HeldUdpPort]:
    """``n`` distinct held ports on ``host`` (all or none: an OSError closes those made)."""
    held: list[HeldUdpPort] = []
    try:
        for _ in range(n):
            held.append(HeldUdpPort(host))
    except OSError:
        for h in held:
            h.close()
        raise
    return held


class HeldTcpPort:
    """One TCP port on ``host`` (an IPv4 address) bound by a socket of ours that never listens,
    for a server to bind and listen on beside it; :meth:`close` frees the port."""

    def __init__(self, host: str = "127.0.0.1") -> None:
        self.host = host
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            self.sock.bind((host, 0))  # no SO_REUSEADDR yet: a port nobody holds
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        except OSError:
            self.sock.close()
            raise
        self.port: int = int(self.sock.getsockname()[1])

    def close(self) -> None:
        """Free the port (idempotent)."""
        with contextlib.suppress(OSError):
            self.sock.close()

    def __enter__(self) -> HeldTcpPort:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
