"""A vehicle connection string checked before anything opens it (no pymavlink import, so a
command can refuse a wrong ``--connect`` at start-up with exit 2 and nothing created).

Accepted, as pymavlink's ``mavlink_connection`` reads them: ``udpin:HOST:PORT`` (listen;
HOST may be empty for every address), ``udpout:HOST:PORT``, ``udp:HOST:PORT`` (= udpin),
``udpbcast:HOST:PORT``, ``tcp:HOST:PORT``, ``tcpin:HOST:PORT``, and a serial device
(``/dev/ttyACM0``, ``COM3``, with an optional ``,BAUD``)."""

from __future__ import annotations

import re

_NET = ("udpin", "udpout", "udp", "udpbcast", "tcp", "tcpin")
_LISTEN = ("udpin", "udp", "tcpin")  # an empty HOST means every local address
_FORMS = ("udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or a serial device "
          "(/dev/ttyACM0[,BAUD])")


def check_connection(url: str) -> str:
    """``url`` if it is a connection pymavlink can open (the forms above); ValueError naming
    what is wrong otherwise (not whether anything answers there)."""
    if not url or url.strip() != url:
        raise ValueError(f"{url!r}: not a MAVLink connection; use {_FORMS}")
    scheme, sep, rest = url.partition(":")
    if sep and scheme.lower() in _NET:
        host, sep2, port = rest.rpartition(":")
        if not sep2 or not port.isdigit() or not 1 <= int(port) <= 65535:
            raise ValueError(f"{url!r}: {scheme} needs HOST:PORT with a port 1-65535, e.g. "
                             f"{scheme}:127.0.0.1:14540")
        if not host and scheme.lower() not in _LISTEN:
            raise ValueError(f"{url!r}: {scheme} needs the vehicle's HOST, e.g. "
                             f"{scheme}:127.0.0.1:{port}")
        return url
    device, comma, baud = url.partition(",")
    if comma and not baud.isdigit():
        raise ValueError(f"{url!r}: the baud rate after ',' must be a whole number")
    if device.startswith("/dev/") or re.fullmatch(r"COM\d+", device, re.IGNORECASE):
        return url
    raise ValueError(f"{url!r}: not a MAVLink connection; use {_FORMS}")


#: Hosts that mean "every local address" for a listening connection.
_WILDCARD_HOSTS = ("", "0.0.0.0", "::")


def _endpoint(url: str) -> tuple[str, str, str]:
    """(role, host, port-or-device) of a checked connection: role ``listen-udp``,
    ``listen-tcp``, ``to-udp``, ``to-tcp`` or ``serial``; host lower-cased (a wildcard listen
    host is ``""``)."""
    scheme, _, rest = url.partition(":")
    scheme = scheme.lower()
    if scheme in _NET:
        host, _, port = rest.rpartition(":")
        host = host.lower()
        if scheme in _LISTEN:
            role = "listen-tcp" if scheme == "tcpin" else "listen-udp"
            return role, "" if host in _WILDCARD_HOSTS else host, port
        role = "to-tcp" if scheme == "tcp" else "to-udp"
        return role, "localhost" if host == "127.0.0.1" else host, port
    device = url.partition(",")[0]
    return "serial", "", device.lower() if device.upper().startswith("COM") else device


def same_endpoint(a: str, b: str) -> bool:
    """True if the checked connections ``a`` and ``b`` would open the same local port or
    device or talk to the same remote address: two listeners of one protocol on one port
    (a wildcard host overlaps every host), two senders to one HOST:PORT (127.0.0.1 and
    localhost alike), or one serial device (baud rates aside)."""
    ra, ha, pa = _endpoint(a)
    rb, hb, pb = _endpoint(b)
    if ra != rb or pa != pb:
        return False
    if ra.startswith("listen-"):
        return ha == hb or "" in (ha, hb)
    return ha == hb
