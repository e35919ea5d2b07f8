"""The common frame of a protocol client over a :class:`gcs.link.VehicleLink` (parameters,
logs, missions): it hears every received frame through a message tap from construction until
:meth:`TapClient.close` (or the end of a ``with`` block); the link stays open."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Self

if TYPE_CHECKING:
    from gcs.link.vehicle import VehicleLink


class TapClient:
    """Base of the protocol clients: ``_tap(msg, monotonic_wall_s) -> bool`` (True: the frame
    was this client's, which wakes the link's waits) is the subclass's; call
    :meth:`_listen` once its own state is set up."""

    link: VehicleLink
    _remove: Any = None

    def _listen(self) -> None:
        """Start hearing the link's frames (once the subclass's state exists)."""
        self._remove = self.link.add_message_tap(self._tap)

    def _tap(self, msg: Any, now: float) -> bool:  # pragma: no cover - every client has one
        raise NotImplementedError

    def close(self) -> None:
        """Stop listening (the link stays open)."""
        if self._remove is not None:
            self._remove()
            self._remove = None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
