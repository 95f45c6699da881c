"""One operator at a time: the control lock.

The first browser that takes control drives; the others watch. Taking control from someone
else needs ``force`` (an explicit take-over), and only the holder can release. While nobody
holds the lock, scripts may drive without taking it, so ``curl`` works out of the box.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

from studio.server.exceptions import ControlHeld, NotControlHolder


@dataclass(frozen=True)
class LockHolder:
    client_id: str
    label: str
    since_s: float  # time.monotonic() when taken


class ControlLock:
    """Thread-safe holder of "who drives"; read by the API, the pose socket and viser callbacks."""

    def __init__(self) -> None:
        self._mutex = threading.Lock()
        self._holder: LockHolder | None = None
        #: actions refused because another client held control, and the last refusal's message:
        #: published in the state, so a watcher (and a test) sees a refusal after its toast is gone
        self.refused_actions = 0
        self.last_refusal = ""

    @property
    def holder(self) -> LockHolder | None:
        return self._holder

    def take(self, client_id: str, label: str = "", force: bool = False) -> LockHolder:
        """Take control; raises :class:`ControlHeld` if another client holds it and not ``force``."""
        with self._mutex:
            current = self._holder
            if current is not None and current.client_id != client_id and not force:
                raise ControlHeld(f"control is held by {_describe(current)}; take over explicitly (force=true)")
            if current is not None and current.client_id == client_id:
                self._holder = LockHolder(client_id, label or current.label, current.since_s)
            else:
                self._holder = LockHolder(client_id, label, time.monotonic())
            return self._holder

    def release(self, client_id: str) -> None:
        """Release control; raises :class:`NotControlHolder` if ``client_id`` does not hold it."""
        with self._mutex:
            if self._holder is None:
                return
            if self._holder.client_id != client_id:
                raise NotControlHolder(f"control is held by {_describe(self._holder)}, not by {client_id}")
            self._holder = None

    def may_drive(self, client_id: str | None) -> bool:
        holder = self._holder
        return holder is None or holder.client_id == client_id

    def check(self, client_id: str | None) -> None:
        """Raise :class:`ControlHeld` unless ``client_id`` may drive now."""
        holder = self._holder
        if holder is not None and holder.client_id != client_id:
            message = f"control is held by {_describe(holder)}; you are watching"
            with self._mutex:
                self.refused_actions += 1
                self.last_refusal = message
            raise ControlHeld(message)


def _describe(holder: LockHolder) -> str:
    return f"'{holder.label}' ({holder.client_id})" if holder.label else holder.client_id
