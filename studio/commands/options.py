"""Argument helpers shared by several commands: comma-separated lists, bed heights, the data folder."""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

from studio.commands.errors import CommandError, one_line

if TYPE_CHECKING:  # the library and the world load only for the commands that use them
    from studio.episodes.library import EpisodeLibrary


def comma_separated(convert, what: str):
    """An argparse ``type`` for ``A,B,C``: a tuple of ``convert(item)`` (blank items skipped);
    anything ``convert`` rejects is a usage error naming ``what`` was expected."""

    def parse(text: str) -> tuple:
        try:
            return tuple(convert(v) for v in text.split(",") if v.strip())
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected comma-separated {what}, got {text!r}") from None

    return parse


def open_library(data_dir: str, command: str = "episodes", create: bool = False) -> EpisodeLibrary:
    """Open (and recover) the data folder, printing its warnings and recoveries on stderr."""
    from studio.episodes.exceptions import EpisodeLibraryError
    from studio.episodes.library import EpisodeLibrary

    try:
        library = EpisodeLibrary(data_dir, create=create)
    except EpisodeLibraryError as exc:
        raise CommandError(str(exc)) from exc
    except OSError as exc:
        raise CommandError(f"cannot open data folder {data_dir}: {exc.strerror or exc}") from exc
    for line in library.notices:
        print(f"studio {command}: {line}", file=sys.stderr)
    for line in library.warnings:
        print(f"studio {command}: warning: {line}", file=sys.stderr)
    return library


def parse_bed_heights(text: str) -> list[float]:
    """``--bed-heights 59,65,71`` as checked heights in cm; anything else is a CommandError."""
    from studio.sim.exceptions import InvalidSetting
    from studio.sim.world import check_bed_height

    try:
        heights = [float(v) for v in text.split(",") if v.strip()]
        if not heights:
            raise ValueError("no heights given")
        return [check_bed_height(h) for h in heights]
    except (ValueError, InvalidSetting) as exc:
        raise CommandError(f"--bed-heights {text!r}: {one_line(exc)}") from exc
