"""The SQLite index of episodes and labels, ``episodes.sqlite`` in the data folder.

It is a cache: everything in it can be rebuilt from the ``.mcap`` files and their label
sidecars (``studio episodes reindex``); an index of another schema version is dropped and
rebuilt that way. One connection per library, guarded by a lock so the server's threads can
share it; WAL mode so a CLI in another process can read meanwhile.
"""

from __future__ import annotations

import json
import sqlite3
import threading
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from datetime import datetime, timezone
from pathlib import Path

from studio.episodes.labels import EpisodeLabels
from studio.episodes.models import EpisodeSummary
from studio.episodes.query import EpisodePage, EpisodeQuery

INDEX_FILE = "episodes.sqlite"
_SCHEMA_VERSION = 2  # 2: the test split, labels_revision, created as fixed-width UTC text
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
    split TEXT CHECK (split IN ('train', 'validation', 'test')),
    tags TEXT NOT NULL DEFAULT '[]',
    labels_revision INTEGER NOT NULL DEFAULT 0
);
"""
_COLUMNS = ("id", "file", "created", "duration_s", "steps", "bed_height_cm", "source", "seed", "operator",
            "software_version", "model_hash", "status", "deleted", "size_bytes", "mtime_ns",
            "success", "phase_boundary_step", "notes", "split", "tags", "labels_revision")
_INSERT = f"INSERT OR REPLACE INTO episodes ({', '.join(_COLUMNS)}) VALUES ({', '.join('?' for _ in _COLUMNS)})"

# The only SQL a query's sort may put in ORDER BY (the query's own text never reaches it).
_SORT_SQL = {
    "id": ("id",),
    "created": ("created",),
    "source": ("source",),
    "bed_height_cm": ("bed_height_cm",),
    "steps": ("steps",),
    "duration_s": ("duration_s",),
    "status": ("deleted", "status"),  # live before trashed, then complete before recovered
    "success": ("success",),  # NULL (unlabelled), 0 (no), 1 (yes)
    "split": ("split",),  # NULL (none) first
    # the tags joined by commas ('' for none): tags hold no '[', ']' or '"' (see EpisodeLabels)
    "tags": ("replace(replace(replace(tags, '[', ''), ']', ''), '\"', '')",),
    "notes": ("notes COLLATE NOCASE",),
}
# Each sort: an index (deleted, its expressions, id), so that a page of the live (or trashed)
# episodes walks its index and stops after offset + limit rows; the source, success, split, bed
# height and notes filters use theirs too, and (deleted, tags) covers the tag filter's scan.
_INDEXES = "".join(
    f"CREATE INDEX IF NOT EXISTS episodes_by_{name} ON episodes "
    f"({', '.join(dict.fromkeys(('deleted', *exprs, 'id')))});\n" for name, exprs in _SORT_SQL.items()
) + "CREATE INDEX IF NOT EXISTS episodes_tag_lists ON episodes (deleted, tags);\n"
_SUCCESS_SQL = {"yes": "success = 1", "no": "success = 0", "unlabelled": "success IS NULL"}
_STATUS_SQL = {"live": "deleted = 0", "trashed": "deleted = 1", "all": None}


class EpisodeIndex:
    """Rows of episodes keyed by id.

    Args:
        path: The database file (created if missing; rebuilt if it is not a readable index).
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self._lock = threading.RLock()
        self._writes = 0  # this connection's changes (PRAGMA data_version counts the others')
        self._menus: tuple[tuple[int, int], list[str], list[str]] | None = None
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
            # another schema: drop it; the library refills the index from the files and sidecars
            db.execute("DROP TABLE IF EXISTS episodes")
        db.execute("PRAGMA journal_mode=WAL")
        db.executescript(_SCHEMA + _INDEXES)
        db.execute(f"PRAGMA user_version={_SCHEMA_VERSION}")
        return db

    def close(self) -> None:
        with self._lock:
            self._db.close()

    @contextmanager
    def _transaction(self, kind: str = "") -> Iterator[sqlite3.Connection]:
        with self._lock:
            if self._db.in_transaction:  # nested in exclusive(): the outer one commits
                yield self._db
                return
            self._db.execute(f"BEGIN {kind}")
            try:
                yield self._db
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
            self._db.execute("COMMIT")

    @contextmanager
    def exclusive(self) -> Iterator[None]:
        """Hold the index's write lock, against this process's threads and other processes alike,
        for a read-check-write (the library's stale-label check); rolled back if it raises."""
        with self._transaction("IMMEDIATE"):
            yield

    # ------------------------------------------------------------------ rows
    def upsert(self, summary: EpisodeSummary, mtime_ns: int) -> None:
        self.upsert_many([(summary, mtime_ns)])

    def upsert_many(self, rows: Iterable[tuple[EpisodeSummary, int]]) -> int:
        """Insert or replace many (summary, file mtime_ns) rows in one transaction; returns how many."""
        values = [_row_of(summary, mtime_ns) for summary, mtime_ns in rows]
        with self._transaction() as db:
            db.executemany(_INSERT, values)
            self._writes += 1
        return len(values)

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

    def query(self, q: EpisodeQuery) -> EpisodePage:
        """One page of the episodes matching ``q``, with the match count and the library's sources and tags."""
        where, args = _where(q)
        direction = "DESC" if q.order == "desc" else "ASC"
        order = ", ".join(f"{expr} {direction}" for expr in dict.fromkeys((*_SORT_SQL[q.sort], "id")))
        with self._transaction():  # one snapshot: the count, the page and the menus agree
            total = self._db.execute(f"SELECT COUNT(*) FROM episodes{where}", args).fetchone()[0]
            # the page's rowids first (a narrow sort), then its rows
            rows = self._db.execute(
                f"SELECT * FROM episodes WHERE rowid IN (SELECT rowid FROM episodes{where} ORDER BY {order} "
                f"LIMIT ? OFFSET ?) ORDER BY {order}", (*args, q.limit, q.offset)).fetchall()
            sources, tags = self._filter_menus()
        return EpisodePage(total=total, offset=q.offset, limit=q.limit, episodes=[_summary_of(r) for r in rows],
                           sources=sources, tags=tags)

    def _filter_menus(self) -> tuple[list[str], list[str]]:
        """Every source and every tag, sorted; computed again only after a change (here or in another process)."""
        key = (self._db.execute("PRAGMA data_version").fetchone()[0], self._writes)
        if self._menus is None or self._menus[0] != key:
            sources = [r[0] for r in self._db.execute("SELECT DISTINCT source FROM episodes ORDER BY source")]
            tags = [r[0] for r in self._db.execute(
                "SELECT DISTINCT j.value FROM (SELECT DISTINCT tags FROM episodes) AS e, json_each(e.tags) AS j "
                "ORDER BY j.value")]
            self._menus = (key, sources, tags)
        return list(self._menus[1]), list(self._menus[2])

    def file_stats(self) -> dict[str, tuple[str, int, int]]:
        """id -> (file, size_bytes, mtime_ns): to tell which files changed since indexing."""
        with self._lock:
            rows = self._db.execute("SELECT id, file, size_bytes, mtime_ns FROM episodes").fetchall()
        return {r["id"]: (r["file"], r["size_bytes"], r["mtime_ns"]) for r in rows}

    def set_labels(self, episode_id: str, labels: EpisodeLabels, version: int) -> None:
        with self._lock:
            self._db.execute("UPDATE episodes SET success = ?, phase_boundary_step = ?, notes = ?, split = ?, tags = ?,"
                             " labels_revision = ? WHERE id = ?", (*_label_columns(labels), version, episode_id))
            self._writes += 1

    def remove(self, episode_ids: list[str]) -> None:
        with self._transaction() as db:
            db.executemany("DELETE FROM episodes WHERE id = ?", [(i,) for i in episode_ids])
            self._writes += 1

    def clear(self) -> None:
        with self._lock:
            self._db.execute("DELETE FROM episodes")
            self._writes += 1


def _where(q: EpisodeQuery) -> tuple[str, tuple]:
    """The WHERE clause of a query's filters (values as parameters only) and its parameters."""
    clauses: list[str] = []
    args: list = []
    if _STATUS_SQL[q.status]:
        clauses.append(_STATUS_SQL[q.status])
    if q.source is not None:
        clauses.append("source = ?")
        args.append(q.source)
    if q.success is not None:
        clauses.append(_SUCCESS_SQL[q.success])
    if q.split == "none":
        clauses.append("split IS NULL")
    elif q.split is not None:
        clauses.append("split = ?")
        args.append(q.split)
    if q.tag is not None:
        # exact: tags are a JSON list of strings without quotes or backslashes, so the quoted
        # tag occurs in the text exactly when it is one of the elements
        clauses.append("instr(tags, ?) > 0")
        args.append(json.dumps(q.tag))
    if q.bed_height_min_cm is not None:
        clauses.append("bed_height_cm >= ?")
        args.append(q.bed_height_min_cm)
    if q.bed_height_max_cm is not None:
        clauses.append("bed_height_cm <= ?")
        args.append(q.bed_height_max_cm)
    if q.text:
        clauses.append("notes LIKE ? ESCAPE '\\'")
        args.append("%" + q.text.replace("\\", "\\\\").replace("%", "\\%").replace("_", "\\_") + "%")
    return (" WHERE " + " AND ".join(clauses) if clauses else ""), tuple(args)


def _created_text(created: datetime) -> str:
    """Fixed-width UTC text, so that text order is time order (pydantic drops zero microseconds)."""
    utc = created.astimezone(timezone.utc) if created.tzinfo else created.replace(tzinfo=timezone.utc)
    return f"{utc:%Y-%m-%dT%H:%M:%S.%f}Z"


def _label_columns(labels: EpisodeLabels) -> tuple:
    success = None if labels.success is None else int(labels.success)
    tags = json.dumps(list(labels.tags), separators=(",", ":"))  # compact: the tags sort reads "a,b"
    return success, labels.phase_boundary_step, labels.notes, labels.split, tags


def _row_of(summary: EpisodeSummary, mtime_ns: int) -> tuple:
    row = summary.model_dump(mode="json", exclude={"labels"})
    row["created"] = _created_text(summary.created)
    row["deleted"] = int(summary.deleted)
    row["mtime_ns"] = mtime_ns
    (row["success"], row["phase_boundary_step"], row["notes"], row["split"],
     row["tags"]) = _label_columns(summary.labels)
    return tuple(row[c] for c in _COLUMNS)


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
