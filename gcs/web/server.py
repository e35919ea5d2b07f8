"""The web view's server: uvicorn on a thread of its own with its own event loop, in the
station's process, and the rules for where it may listen.

:func:`parse_address` reads ``[HOST:]PORT``; :func:`check_bind` refuses a non-loopback
address unless ``public`` is set, and then insists on a token (generated when none is
given). :class:`WebServer` starts uvicorn with the limits that keep a hostile or broken
client from costing more than its own connection: at most ``max_connections`` at once (503
beyond), request heads of at most :data:`MAX_HEAD_BYTES`, WebSocket messages of at most
:data:`WS_MAX_BYTES`, idle keep-alive connections closed after 5 s. Its failure to start
raises :class:`WebError`; a failure later ends only its thread (the flight does not depend on
it; :attr:`WebServer.failed` says why).
"""

from __future__ import annotations

import ipaddress
import secrets
import socket
import threading
import time
from dataclasses import dataclass
from typing import Any

#: Largest request head (request line + headers) uvicorn's h11 accepts, bytes.
MAX_HEAD_BYTES = 16 * 1024
#: Largest WebSocket message a page may send, bytes (it has nothing to say).
WS_MAX_BYTES = 4096
#: Open connections at once (HTTP and WebSocket); uvicorn answers 503 beyond.
MAX_CONNECTIONS = 64


class WebError(RuntimeError):
    """The web view cannot start as asked; ``str()`` is one line for the operator."""


@dataclass(frozen=True)
class Bind:
    """Where to listen and the token a page must present (None: none needed)."""

    host: str
    port: int
    token: str | None

    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        q = f"?token={self.token}" if self.token else ""
        return f"http://{host}:{self.port}/{q}"


def parse_address(text: str) -> tuple[str, int]:
    """``PORT``, ``HOST:PORT`` or ``[IPv6]:PORT`` -> (host, port); host defaults to
    127.0.0.1; port 0 picks a free one. WebError when malformed."""
    t = text.strip()
    host, _, port_s = t.rpartition(":")
    host = host.strip("[]") or "127.0.0.1"
    try:
        port = int(port_s)
    except ValueError:
        raise WebError(f"--web {text!r}: expected [HOST:]PORT") from None
    if not 0 <= port <= 65535:
        raise WebError(f"--web {text!r}: port out of range")
    return host, port


def is_loopback(host: str) -> bool:
    """127.0.0.0/8, ::1 or 'localhost'."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_bind(host: str, port: int, *, public: bool, token: str | None) -> Bind:
    """The :class:`Bind` for ``host:port``: a loopback address needs nothing (a ``token``
    given is still required by the page); any other needs ``public`` and gets ``token`` or
    a fresh random one. WebError otherwise."""
    if not is_loopback(host):
        if not public:
            raise WebError(
                f"--web {host}:{port} listens beyond this machine: add --web-public "
                "(the page then needs the token printed at start)"
            )
        token = token or secrets.token_urlsafe(24)
    return Bind(host, port, token or None)


#: Longest map-tile URL template accepted, characters.
MAX_TILES_URL = 512


def check_tiles(url: str | None) -> str | None:
    """``--web-tiles URL``: an ``http://`` or ``https://`` template with ``{z}``, ``{x}`` and
    ``{y}`` (slippy-map tiles, Web Mercator, 256 px, e.g. a local tile server's
    ``http://127.0.0.1:8080/{z}/{x}/{y}.png``), returned as given; None passes through.
    WebError when it is not one (the page would fetch nothing useful from it)."""
    if url is None:
        return None
    bad = None
    if not url.startswith(("http://", "https://")):
        bad = "expected an http:// or https:// URL"
    elif any(k not in url for k in ("{z}", "{x}", "{y}")):
        bad = "the URL needs {z}, {x} and {y}"
    elif len(url) > MAX_TILES_URL:
        bad = f"longer than {MAX_TILES_URL} characters"
    elif any(c.isspace() or c in "\"'<>`\\" for c in url):
        bad = "blanks, quotes, <, > or backslashes in the URL"
    if bad:
        raise WebError(f"--web-tiles {url[:80]!r}: {bad}")
    return url


def listening_socket(host: str) -> socket.socket:
    """A TCP socket bound to ``host`` on a port the kernel picks, held until uvicorn serves on
    it (no port number is handed on while nobody holds it: docs/web.md)."""
    sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as uvicorn binds
        sock.bind((host, 0))
    except OSError:
        sock.close()
        raise
    sock.set_inheritable(True)
    return sock


class WebServer:
    """uvicorn serving ``app`` at ``bind`` on a daemon thread (see the module docstring)."""

    def __init__(self, app: Any, bind: Bind, *, max_connections: int = MAX_CONNECTIONS) -> None:
        import uvicorn  # lazy: uvicorn only to serve; `gcs run` loads this module for WebError

        self.bind = bind
        #: port 0: the socket bound here and handed to uvicorn (None: uvicorn binds the port)
        self._sock: socket.socket | None = None
        if bind.port == 0:
            try:
                self._sock = listening_socket(bind.host)
            except OSError as exc:
                raise WebError(f"web view cannot listen on {bind.host}: {exc}") from None
            bind = Bind(bind.host, int(self._sock.getsockname()[1]), bind.token)
            self.bind = bind
        self.config = uvicorn.Config(
            app,
            host=bind.host,
            port=bind.port,
            log_level="warning",
            access_log=False,
            lifespan="off",
            log_config=None,
            ws="websockets-sansio",
            ws_max_size=WS_MAX_BYTES,
            ws_ping_interval=20.0,
            ws_ping_timeout=20.0,
            limit_concurrency=max_connections,
            h11_max_incomplete_event_size=MAX_HEAD_BYTES,
            timeout_keep_alive=5,
            timeout_graceful_shutdown=2,
        )
        self.server = uvicorn.Server(self.config)
        self.failed = ""
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        return self.bind.url()

    def start(self, timeout_s: float = 10.0) -> str:
        """Serve on a thread of its own; returns the page's URL once listening, or raises
        :class:`WebError` (address in use, not permitted, ...)."""
        self._thread = threading.Thread(target=self._serve, name="gcs-web", daemon=True)
        self._thread.start()
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.server.started:
                return self.url
            if not self._thread.is_alive():
                break
            time.sleep(0.02)
        self.server.should_exit = True
        raise WebError(
            f"web view did not start on {self.bind.host}:{self.bind.port}"
            + (f": {self.failed}" if self.failed else "")
        )

    def _serve(self) -> None:
        try:
            self.server.run(sockets=None if self._sock is None else [self._sock])
        except BaseException as exc:  # SystemExit from a failed bind included
            self.failed = self.failed or f"{type(exc).__name__}: {exc}"
        if not self.server.started and not self.failed:
            self.failed = "could not listen (address in use or not permitted?)"

    def stop(self, timeout_s: float = 5.0) -> None:
        """Ask uvicorn to exit and wait up to ``timeout_s`` for its thread."""
        self.server.should_exit = True
        if self._thread is not None:
            self._thread.join(timeout=timeout_s)
            if self._thread.is_alive():
                self.server.force_exit = True
                self._thread.join(timeout=timeout_s)
        if self._sock is not None:
            self._sock.close()  # uvicorn closes it on shutdown; not if it never started
        replays = getattr(getattr(self.config.app, "state", None), "replays", None)
        if replays is not None:
            replays.close()

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()
