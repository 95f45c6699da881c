"""A job's output, line by line: ``--progress-jsonl`` lines become events, the rest is the log,
and the last ``studio VERB: error: ...`` line (or the last line at all) says why a job failed."""

from __future__ import annotations

import json
import re
import signal
from pathlib import Path
from typing import Any

#: the ``type`` of the lines `studio train / eval / dagger --progress-jsonl` print
PROTOCOL_TYPES = frozenset({"progress", "epoch", "trial", "result"})
_ERROR_LINE = re.compile(r"^studio [\w-]+: error: ")
_LONGEST_LINE = 4000  # a line kept on a record or in an event is cut to this many characters


def protocol_line(line: str) -> dict[str, Any] | None:
    """The JSON object of a ``--progress-jsonl`` line (its ``type`` one of :data:`PROTOCOL_TYPES`), else None."""
    if not line.startswith("{"):
        return None
    try:
        value = json.loads(line)
    except ValueError:
        return None
    if isinstance(value, dict) and value.get("type") in PROTOCOL_TYPES:
        return value
    return None


def is_error_line(line: str) -> bool:
    """A command's one-line refusal: ``studio train: error: ...``."""
    return _ERROR_LINE.match(line) is not None


def cut(line: str) -> str:
    return line if len(line) <= _LONGEST_LINE else line[:_LONGEST_LINE - 3] + "..."


def describe_exit(code: int) -> str:
    """``exited with code 3``, ``ended by signal SIGKILL``."""
    if code < 0:
        try:
            return f"ended by signal {signal.Signals(-code).name}"
        except ValueError:
            return f"ended by signal {-code}"
    return f"exited with code {code}"


class LineReader:
    """Follows a growing log file from an offset, giving whole lines (a partial last line waits)."""

    def __init__(self, path: Path, offset: int) -> None:
        self._file = open(path, "rb")  # noqa: SIM115  (kept open while the job runs)
        self._file.seek(offset)
        self._partial = b""

    def lines(self, final: bool = False) -> list[str]:
        """The lines written since the last call (``final``: the partial last one too)."""
        parts = (self._partial + self._file.read()).split(b"\n")
        self._partial = parts.pop()
        if final and self._partial:
            parts.append(self._partial)
            self._partial = b""
        return [p.decode("utf-8", errors="replace").rstrip("\r") for p in parts]

    def close(self) -> None:
        self._file.close()


def tail_lines(path: Path, count: int, limit_bytes: int = 4 << 20) -> list[str]:
    """The last ``count`` lines of the log at ``path`` that are not ``--progress-jsonl`` lines
    (at most its last ``limit_bytes`` read); [] if there is no log yet."""
    try:
        with open(path, "rb") as fh:
            fh.seek(0, 2)
            size = fh.tell()
            fh.seek(max(0, size - limit_bytes))
            data = fh.read()
    except FileNotFoundError:
        return []
    lines = data.decode("utf-8", errors="replace").splitlines()
    if size > limit_bytes and lines:
        lines = lines[1:]  # the first may be cut
    kept = [line for line in lines if protocol_line(line) is None]
    return kept[-count:] if count > 0 else []
