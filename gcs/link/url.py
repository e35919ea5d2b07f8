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
