"""The keyboard map, in one place for the page, the 3D view's hotkeys and the help overlay.

Viser has no raw key events, so keys that must also work while the 3D view has focus are
registered there as command-palette hotkeys (``gui.add_command(hotkey=...)``). Live keys act
on the server; the Episodes view's triage keys act on the page's timeline and labels, so a
3D-view hotkey for one of them is relayed to the page of the browser that pressed it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

LiveAction = Literal["toggle_mode", "record_start", "record_stop", "takeover"]
ReviewAction = Literal["review_previous", "review_next", "review_play", "review_step_back", "review_step_forward",
                       "review_success", "review_failure", "review_validation", "review_trash", "review_undo"]
Action = Literal[LiveAction, ReviewAction, "help"]
View = Literal["live", "episodes", "any"]


@dataclass(frozen=True)
class Key:
    """One binding: the key on the page, the action, the view it acts in, the viser hotkey (None = page only)."""

    key: str
    action: Action
    description: str
    viser_hotkey: str | None
    view: View = "live"


KEYS: tuple[Key, ...] = (
    Key("H", "toggle_mode", "toggle soft / hard impedance", "H"),
    Key("R", "record_start", "start recording an episode", "R"),
    Key("S", "record_stop", "stop recording", "S"),
    Key("O", "takeover", "take over from the policy / hand back to it", "O"),
    Key("K", "review_previous", "previous episode", "K", "episodes"),
    Key("J", "review_next", "next episode", "J", "episodes"),
    Key(" ", "review_play", "play / pause the replay", "space", "episodes"),
    Key("ArrowLeft", "review_step_back", "step back (Shift: 10 steps)", "arrowleft", "episodes"),
    Key("ArrowRight", "review_step_forward", "step forward (Shift: 10 steps)", "arrowright", "episodes"),
    Key("Y", "review_success", "mark success", "Y", "episodes"),
    Key("N", "review_failure", "mark failure", "N", "episodes"),
    Key("V", "review_validation", "set split: validation", "V", "episodes"),
    Key("T", "review_trash", "trash the episode (restorable)", "T", "episodes"),
    Key("U", "review_undo", "undo the last change", "U", "episodes"),
    Key("?", "help", "show / hide this help", None, "any"),
)

REVIEW_ACTIONS: frozenset[str] = frozenset(k.action for k in KEYS if k.view == "episodes")
