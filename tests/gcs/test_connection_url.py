"""A wrong vehicle connection string is refused before anything opens it: the checker's
forms and messages, and each command that takes one exiting 2 with one line, creating no run
directory and starting no mock."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from gcs.link.url import check_connection, same_endpoint

ROOT = Path(__file__).resolve().parents[2]

GOOD = ["udpin:127.0.0.1:14540", "udpin::14550", "udpin:0.0.0.0:14540", "udpout:10.0.0.2:14555",
        "udp:127.0.0.1:14550", "tcp:127.0.0.1:5760", "tcpin:0.0.0.0:5760",
        "udpbcast:192.168.1.255:14550", "/dev/ttyACM0", "/dev/ttyUSB0,57600", "COM3",
        "com12,921600"]
BAD = {
    "udpin:x": "needs HOST:PORT",
    "udpin:127.0.0.1": "needs HOST:PORT",
    "udpin:127.0.0.1:0": "port 1-65535",
    "udpin:127.0.0.1:70000": "port 1-65535",
    "udpout::14550": "needs the vehicle's HOST",
    "tcp::5760": "needs the vehicle's HOST",
    "foo": "not a MAVLink connection",
    "": "not a MAVLink connection",
    " udpin:127.0.0.1:14540": "not a MAVLink connection",
    "/dev/ttyACM0,fast": "baud rate",
    "http://127.0.0.1:14540": "not a MAVLink connection",
}


@pytest.mark.parametrize("url", GOOD)
def test_the_forms_pymavlink_opens_are_accepted(url: str) -> None:
    assert check_connection(url) == url


@pytest.mark.parametrize(("url", "why"), BAD.items(), ids=list(BAD))
def test_a_wrong_connection_is_named_with_what_is_wrong(url: str, why: str) -> None:
    with pytest.raises(ValueError, match=why) as info:
        check_connection(url)
    assert repr(url) in str(info.value)


@pytest.mark.parametrize("argv", [
    ["run", "missions/hover.toml", "--headless", "--connect", "udpin:x", "--out", "{out}"],
    ["check", "missions/hover.toml", "--connect", "udpin:127.0.0.1:99999"],
    ["params", "pull", "--connect", "foo", "--out", "{out}"],
    ["logs", "list", "--connect", "tcp::5760"],
    ["mission", "pull", "udpin:x", "-o", "{out}"],
    ["identify", "--fly", "missions/circle.toml", "--connect", "bad", "--out", "{out}"],
], ids=["run", "check", "params", "logs", "mission", "identify"])
def test_each_command_refuses_it_with_exit_2_and_creates_nothing(argv: list[str],
                                                                 tmp_path: Path) -> None:
    out = tmp_path / "out"
    args = [a.replace("{out}", str(out)) for a in argv]
    p = subprocess.run([sys.executable, "-m", "gcs.cli", *args], cwd=ROOT, capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 2, p.stdout + p.stderr
    assert "Traceback" not in p.stderr
    assert "connect" in p.stderr.lower() or "udpin" in p.stderr or "MAVLink" in p.stderr
    assert not out.exists()


@pytest.mark.parametrize(
    ("a", "b", "same"),
    [
        ("udpin:127.0.0.1:14540", "udpin:127.0.0.1:14540", True),
        ("udpin:0.0.0.0:14540", "udpin:127.0.0.1:14540", True),  # the wildcard covers it
        ("udpin::14540", "udp:127.0.0.1:14540", True),  # udp is udpin
        ("udpin:127.0.0.1:14540", "udpin:127.0.0.1:14541", False),
        ("udpin:127.0.0.1:14540", "udpin:127.0.0.2:14540", False),
        ("udpin:127.0.0.1:5760", "tcpin:127.0.0.1:5760", False),  # UDP and TCP ports differ
        ("udpout:10.0.0.2:14555", "udpout:10.0.0.2:14555", True),
        ("udpout:127.0.0.1:14555", "udpout:localhost:14555", True),
        ("udpout:10.0.0.2:14555", "udpout:10.0.0.3:14555", False),
        ("udpout:10.0.0.2:14555", "udpin:0.0.0.0:14555", False),  # a remote port, a local one
        ("tcp:127.0.0.1:5760", "tcp:127.0.0.1:5760", True),
        ("/dev/ttyACM0", "/dev/ttyACM0,57600", True),
        ("/dev/ttyACM0", "/dev/ttyACM1", False),
        ("COM3", "com3,921600", True),
    ],
)
def test_same_endpoint_tells_two_vehicles_on_one_port(a: str, b: str, same: bool) -> None:
    assert same_endpoint(check_connection(a), check_connection(b)) is same
    assert same_endpoint(b, a) is same
