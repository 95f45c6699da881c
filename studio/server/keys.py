"""The keyboard map, in one place for the page, the 3D view's hotkeys and the help overlay.

Viser has no raw key events, so keys that must also work while the 3D view has focus are
registered there as command-palette hotkeys (``gui.add_command(hotkey=...)``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

Action = Literal["toggle_mode", "record_start", "record_stop", "help"]


@dataclass(frozen=True)
class Key:
    """One binding: the key on the page, the action, and the viser hotkey (None = page only)."""

    key: str
    action: Action
    description: str
    viser_hotkey: str | None


KEYS: tuple[Key, ...] = (
    Key("H", "toggle_mode", "toggle soft / hard impedance", "H"),
    Key("R", "record_start", "start recording an episode", "R"),
    Key("S", "record_stop", "stop recording", "S"),
    Key("?", "help", "show / hide this help", None),
)
