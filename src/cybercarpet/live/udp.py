"""The socket ownership shared by every UDP endpoint of the live system (tracker sources
and senders, VR publisher): one socket, closed once, usable as a context manager."""

from __future__ import annotations

import socket
from types import TracebackType
from typing import Self


class UdpSocketOwner:
    """Owns ``self._sock`` (a UDP socket, or None once closed)."""

    _sock: socket.socket | None

    @property
    def closed(self) -> bool:
        """True once :meth:`close` has been called."""
        return self._sock is None

    def close(self) -> None:
        """Close the socket. Idempotent."""
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


class UdpReceiver(UdpSocketOwner):
    """A bound UDP source (the tracker inputs): its address and its outcome counters."""

    _address: tuple[str, int]
    _stats: dict[str, int]

    @property
    def address(self) -> tuple[str, int]:
        """The bound ``(host, port)`` (useful with ``port=0``)."""
        return self._address

    @property
    def stats(self) -> dict[str, int]:
        """Counters by outcome (a copy)."""
        return dict(self._stats)
