"""The web view's command-line flags as given (light: a command without ``--web`` imports
nothing else of the web view). Checked and turned into options by
:func:`gcs.web.live.web_from_flags`."""

from __future__ import annotations

from dataclasses import dataclass

from gcs.web.server import WebError


@dataclass(frozen=True)
class WebFlags:
    """The web view's command-line flags as given: ``--web [HOST:]PORT`` (None: no web view),
    ``--web-public``, ``--web-token``, ``--web-tiles URL``."""

    web: str | None = None
    public: bool = False
    token: str | None = None
    tiles: str | None = None

    def wanted(self) -> bool:
        """True with ``--web``; False without it. WebError for ``--web-public`` or
        ``--web-tiles`` given without ``--web``."""
        if self.web is not None:
            return True
        stray = [name for name, given in (("--web-public", self.public),
                                          ("--web-tiles", self.tiles)) if given]
        if stray:
            raise WebError(f"{', '.join(stray)} needs --web [HOST:]PORT")
        return False
