"""Progress bars: on a terminal only, on stderr, so `--json` output on stdout stays clean; and
``--progress-jsonl`` lines on stdout for a job runner (:class:`ProgressLines`)."""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Iterable, Iterator
from typing import TypeVar

from tqdm import tqdm

T = TypeVar("T")


def bar_enabled(json_output: bool = False) -> bool:
    """A bar shows when stderr is a terminal, and never for --json output to a pipe."""
    if json_output and not sys.stdout.isatty():
        return False
    return sys.stderr.isatty()


def progress(items: Iterable[T], total: int | None = None, desc: str = "", json_output: bool = False,
             unit: str = "it") -> Iterator[T]:
    return iter(tqdm(items, total=total, desc=desc, unit=unit, file=sys.stderr, dynamic_ncols=True,
                     disable=not bar_enabled(json_output), leave=False))


def bar(total: int, desc: str = "", json_output: bool = False, unit: str = "it") -> tqdm:
    """A manual bar (call .update(n) / .set_postfix(...) / .close())."""
    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, dynamic_ncols=True,
                disable=not bar_enabled(json_output), leave=False)


class ProgressLines:
    """``--progress-jsonl``: one JSON object a line on stdout, for a job runner to follow.

    Each line has a ``type``: ``progress`` (``step`` of ``steps`` done, ``elapsed_s``, ``eta_s``,
    and what the command adds, e.g. ``epoch`` / ``epochs``), a row of the command's own (``epoch``,
    ``trial``) or ``result`` (the summary ``--json`` would print). Progress lines come at most every
    ``min_interval_s`` (the last step of a pass always), so a fast loop does not flood the reader.

    Args:
        min_interval_s: The least time between two progress lines.
    """

    def __init__(self, min_interval_s: float = 0.2) -> None:
        self.min_interval_s = min_interval_s
        self._started = time.perf_counter()
        self._last_progress = -math.inf
        self._done_at_start: int | None = None

    def emit(self, kind: str, **fields) -> None:
        """Print one line ``{"type": kind, **fields}`` (non-finite numbers as null) and flush it."""
        print(json.dumps({"type": kind, **_finite(fields)}), flush=True)

    def progress(self, done: int, total: int, force: bool = False, **fields) -> None:
        """A progress line, called as each unit of work ends: ``done`` of ``total`` units across the
        whole command (a resumed run starts part-way: the ETA is this session's rate from its first
        unit over what is left), with ``fields`` (``epoch``, ``step``, ``steps`` ...)."""
        now = time.perf_counter()
        if self._done_at_start is None:
            self._done_at_start = max(done - 1, 0)
        if not force and now - self._last_progress < self.min_interval_s:
            return
        self._last_progress = now
        elapsed_s = now - self._started
        session_done = done - self._done_at_start
        eta_s = elapsed_s / session_done * max(total - done, 0) if session_done > 0 else None
        self.emit("progress", **fields, elapsed_s=round(elapsed_s, 3),
                  eta_s=None if eta_s is None else round(eta_s, 3))


def _finite(value):
    """``value`` with NaN / inf floats replaced by None (JSON has neither), lists and dicts throughout."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value
