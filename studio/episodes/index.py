"""The SQLite index of episodes and labels, ``episodes.sqlite`` in the data folder.

It is a cache: everything in it can be rebuilt from the ``.mcap`` files and their label
sidecars (``studio episodes reindex``). One connection per library, guarded by a lock so
the server's threads can share it; WAL mode so a CLI in another process can read meanwhile.
"""

from __future__ import annotations

import json
import sqlite3
import threading
from pathlib import Path

from studio.episodes.labels import EpisodeLabels
from studio.episodes.models import EpisodeSummary

INDEX_FILE = "episodes.sqlite"
_SCHEMA_VERSION = 1
_SCHEMA = """
CREATE TABLE IF NOT EXISTS episodes (
    id TEXT PRIMARY KEY,
    file TEXT NOT NULL,
    created TEXT NOT NULL,
    duration_s REAL NOT NULL,
    steps INTEGER NOT NULL,
    bed_height_cm REAL NOT NULL,
    source TEXT NOT NULL,
    seed INTEGER,
    operator TEXT NOT NULL DEFAULT '',
    software_version TEXT NOT NULL DEFAULT '',
    model_hash TEXT,
    status TEXT NOT NULL CHECK (status IN ('complete', 'recovered')),
    deleted INTEGER NOT NULL DEFAULT 0,
    size_bytes INTEGER NOT NULL,
    mtime_ns INTEGER NOT NULL,
    success INTEGER,
    phase_boundary_step INTEGER,
    notes TEXT NOT NULL DEFAULT '',
    split TEXT CHECK (split IN ('train', 'validation')),
    tags TEXT NOT NULL DEFAULT '[]'
);
CREATE INDEX IF NOT EXISTS episodes_created ON episodes (created);
"""
_COLUMNS = ("id", "file", "created", "duration_s", "steps", "bed_height_cm", "source", "seed", "operator",
            "software_version", "model_hash", "status", "deleted", "size_bytes", "mtime_ns",
            "success", "phase_boundary_step", "notes", "split", "tags")


class EpisodeIndex:
    """Rows of episodes keyed by id.

    Args:
        path: The database file (created if missing; rebuilt if it is not a readable index).
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self._lock = threading.Lock()
        self.rebuilt_reason: str | None = None
        try:
            self._db = self._connect()
        except sqlite3.DatabaseError as exc:
            if isinstance(exc, sqlite3.OperationalError):  # locked, read-only...: not ours to move
                raise
            # a cache only: set the unreadable one aside (never delete) and start afresh
            aside = path.with_name(path.name + ".unreadable")
            path.replace(aside)
            self.rebuilt_reason = f"{path.name} was unreadable ({exc}); kept as {aside.name}, index rebuilt"
            self._db = self._connect()

    def _connect(self) -> sqlite3.Connection:
        db = sqlite3.connect(self.path, timeout=10.0, check_same_thread=False, isolation_level=None)
        db.row_factory = sqlite3.Row
        version = db.execute("PRAGMA user_version").fetchone()[0]
        if version not in (0, _SCHEMA_VERSION):
            db.execute("DROP TABLE IF EXISTS episodes")
        db.execute("PRAGMA journal_mode=WAL")
        db.executescript(_SCHEMA)
        db.execute(f"PRAGMA user_version={_SCHEMA_VERSION}")
        return db

    def close(self) -> None:
        with self._lock:
            self._db.close()

    # ------------------------------------------------------------------ rows
    def upsert(self, summary: EpisodeSummary, mtime_ns: int) -> None:
        row = _row_of(summary, mtime_ns)
        placeholders = ", ".join("?" for _ in _COLUMNS)
        with self._lock:
            self._db.execute(f"INSERT OR REPLACE INTO episodes ({', '.join(_COLUMNS)}) VALUES ({placeholders})",
                             [row[c] for c in _COLUMNS])

    def get(self, episode_id: str) -> EpisodeSummary | None:
        with self._lock:
            row = self._db.execute("SELECT * FROM episodes WHERE id = ?", (episode_id,)).fetchone()
        return _summary_of(row) if row is not None else None

    def all(self, deleted: bool | None = False) -> list[EpisodeSummary]:
        """Episodes oldest first; ``deleted`` False = live only, True = trash only, None = both."""
        query, args = "SELECT * FROM episodes", ()
        if deleted is not None:
            query, args = query + " WHERE deleted = ?", (int(deleted),)
        with self._lock:
            rows = self._db.execute(query + " ORDER BY created, id", args).fetchall()
        return [_summary_of(r) for r in rows]

    def file_stats(self) -> dict[str, tuple[str, int, int]]:
        """id -> (file, size_bytes, mtime_ns): to tell which files changed since indexing."""
        with self._lock:
            rows = self._db.execute("SELECT id, file, size_bytes, mtime_ns FROM episodes").fetchall()
        return {r["id"]: (r["file"], r["size_bytes"], r["mtime_ns"]) for r in rows}

    def set_labels(self, episode_id: str, labels: EpisodeLabels) -> None:
        with self._lock:
            self._db.execute("UPDATE episodes SET success = ?, phase_boundary_step = ?, notes = ?, split = ?, tags = ?"
                             " WHERE id = ?", (*_label_columns(labels), episode_id))

    def remove(self, episode_ids: list[str]) -> None:
        with self._lock:
            self._db.executemany("DELETE FROM episodes WHERE id = ?", [(i,) for i in episode_ids])

    def clear(self) -> None:
        with self._lock:
            self._db.execute("DELETE FROM episodes")


def _label_columns(labels: EpisodeLabels) -> tuple:
    success = None if labels.success is None else int(labels.success)
    return success, labels.phase_boundary_step, labels.notes, labels.split, json.dumps(list(labels.tags))


def _row_of(summary: EpisodeSummary, mtime_ns: int) -> dict:
    row = summary.model_dump(mode="json", exclude={"labels"})
    row["deleted"] = int(summary.deleted)
    row["mtime_ns"] = mtime_ns
    (row["success"], row["phase_boundary_step"], row["notes"], row["split"],
     row["tags"]) = _label_columns(summary.labels)
    return row


def _summary_of(row: sqlite3.Row) -> EpisodeSummary:
    data = {k: row[k] for k in row.keys()}
    labels = EpisodeLabels(
        success=None if data["success"] is None else bool(data["success"]),
        phase_boundary_step=data["phase_boundary_step"], notes=data["notes"], split=data["split"],
        tags=tuple(json.loads(data["tags"])),
    )
    data["deleted"] = bool(data["deleted"])
    for key in ("success", "phase_boundary_step", "notes", "split", "tags", "mtime_ns"):
        data.pop(key)
    return EpisodeSummary(**data, labels=labels)
