"""Progress bars: on a terminal only, on stderr, so `--json` output on stdout stays clean."""

from __future__ import annotations

import sys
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
