"""The ``jobs`` table, in the library's SQLite file (``DATA/episodes.sqlite``).

Its own connection (WAL, so the episode index's connection and a CLI read meanwhile), and its own
schema version in a ``jobs_meta`` table: ``PRAGMA user_version`` is the episode index's, which
drops and rebuilds only its ``episodes`` table (a cache), never this one (a record).
"""

from __future__ import annotations

import json
import os
import sqlite3
import threading
from collections.abc import Iterable
from datetime import datetime
from pathlib import Path
from typing import Any

from studio.core.clock import utc_now
from studio.episodes.index import INDEX_FILE
from studio.jobs.exceptions import JobStoreError, UnknownJob
from studio.jobs.models import JobRecord, JobSpec

SCHEMA_VERSION = 1
_SCHEMA = """
CREATE TABLE IF NOT EXISTS jobs (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    id TEXT NOT NULL UNIQUE,
    kind TEXT NOT NULL CHECK (kind IN ('train', 'eval', 'dagger')),
    params TEXT NOT NULL,
    args TEXT NOT NULL,
    run_dir TEXT NOT NULL,
    threads INTEGER NOT NULL,
    state TEXT NOT NULL CHECK (state IN ('queued', 'running', 'done', 'failed', 'cancelled', 'interrupted')),
    created TEXT NOT NULL,
    started TEXT,
    ended TEXT,
    exit_code INTEGER,
    last_error_line TEXT,
    pid INTEGER,
    progress TEXT,
    result TEXT
);
CREATE INDEX IF NOT EXISTS jobs_state ON jobs (state, seq);
"""
_JSON_COLUMNS = ("params", "args", "progress", "result")
_TIME_COLUMNS = ("created", "started", "ended")
_UPDATABLE = frozenset({"state", "started", "ended", "exit_code", "last_error_line", "pid", "progress", "result"})


class JobStore:
    """Jobs keyed by id, in submission order.

    Args:
        data_dir: The data folder; the table lives in its ``episodes.sqlite`` (created if missing).

    Raises:
        JobStoreError: The file is not a readable database, or its jobs table was written by a
            newer studio (left as it is).
    """

    def __init__(self, data_dir: str | os.PathLike) -> None:
        self.data_dir = Path(data_dir)
        self.path = self.data_dir / INDEX_FILE
        self._lock = threading.Lock()
        self.data_dir.mkdir(parents=True, exist_ok=True)
        try:
            self._db = self._connect()
        except sqlite3.DatabaseError as exc:
            raise JobStoreError(f"cannot open the jobs table in {self.path}: {exc}") from None

    def _connect(self) -> sqlite3.Connection:
        db = sqlite3.connect(self.path, timeout=10.0, check_same_thread=False, isolation_level=None)
        db.row_factory = sqlite3.Row
        try:
            db.execute("PRAGMA journal_mode=WAL")
            db.execute("BEGIN IMMEDIATE")
            db.execute("CREATE TABLE IF NOT EXISTS jobs_meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)")
            row = db.execute("SELECT value FROM jobs_meta WHERE key = 'schema_version'").fetchone()
            version = int(row["value"]) if row is not None else None
            if version is not None and version > SCHEMA_VERSION:
                raise JobStoreError(f"the jobs table in {self.path} is version {version}, newer than this "
                                    f"studio's ({SCHEMA_VERSION}): use the studio that wrote it")
            for statement in _SCHEMA.split(";"):
                if statement.strip():
                    db.execute(statement)
            db.execute("INSERT OR REPLACE INTO jobs_meta (key, value) VALUES ('schema_version', ?)",
                       (str(SCHEMA_VERSION),))
            db.execute("COMMIT")
        except BaseException:
            if db.in_transaction:
                db.execute("ROLLBACK")
            db.close()
            raise
        return db

    def close(self) -> None:
        with self._lock:
            self._db.close()

    def __enter__(self) -> JobStore:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ rows
    def add(self, spec: JobSpec) -> JobRecord:
        """A new ``queued`` job of ``spec``."""
        from studio.episodes.ids import new_episode_id  # the same short, sortable, file-safe ids

        while True:
            record = JobRecord(id=new_episode_id(), kind=spec.kind, params=spec.params, args=spec.args,
                               run_dir=spec.run_dir, threads=spec.threads, state="queued", created=utc_now())
            row = _row_of(record)
            columns = ", ".join(row)
            try:
                with self._lock:
                    self._db.execute(f"INSERT INTO jobs ({columns}) VALUES ({', '.join('?' for _ in row)})",
                                     list(row.values()))
                return record
            except sqlite3.IntegrityError:  # the same id drawn twice in one second: draw again
                continue

    def get(self, job_id: str) -> JobRecord:
        """The job ``job_id``.

        Raises:
            UnknownJob: No such job.
        """
        with self._lock:
            row = self._db.execute("SELECT * FROM jobs WHERE id = ?", (job_id,)).fetchone()
        if row is None:
            raise UnknownJob(f"no job {job_id!r} in {self.data_dir}")
        return _record_of(row)

    def list(self, states: Iterable[str] | None = None, limit: int | None = None) -> list[JobRecord]:
        """Jobs newest first (``states``: only those; ``limit``: at most that many)."""
        query, args = "SELECT * FROM jobs", []
        if states is not None:
            states = list(states)
            query += f" WHERE state IN ({', '.join('?' for _ in states)})"
            args += states
        query += " ORDER BY seq DESC"
        if limit is not None:
            query += " LIMIT ?"
            args.append(int(limit))
        with self._lock:
            rows = self._db.execute(query, args).fetchall()
        return [_record_of(r) for r in rows]

    def next_queued(self) -> JobRecord | None:
        """The oldest queued job (first in, first out)."""
        with self._lock:
            row = self._db.execute("SELECT * FROM jobs WHERE state = 'queued' ORDER BY seq LIMIT 1").fetchone()
        return _record_of(row) if row is not None else None

    def update(self, job_id: str, only_if: Iterable[str] | None = None, **fields: Any) -> JobRecord | None:
        """Set ``fields`` (state, started, ended, exit_code, last_error_line, pid, progress, result)
        of ``job_id``; with ``only_if``, only while its state is one of those (None: it was not).

        Raises:
            UnknownJob: No such job.
        """
        unknown = set(fields) - _UPDATABLE
        if unknown:
            raise ValueError(f"not a job field to update: {', '.join(sorted(unknown))}")
        values = {k: _column_value(k, v) for k, v in fields.items()}
        query = f"UPDATE jobs SET {', '.join(f'{k} = ?' for k in values)} WHERE id = ?"
        args = [*values.values(), job_id]
        if only_if is not None:
            states = list(only_if)
            query += f" AND state IN ({', '.join('?' for _ in states)})"
            args += states
        with self._lock:
            changed = self._db.execute(query, args).rowcount
        if not changed:
            self.get(job_id)  # UnknownJob if there is none
            return None
        return self.get(job_id)


def _column_value(column: str, value: Any) -> Any:
    if value is None:
        return None
    if column in _JSON_COLUMNS:
        return json.dumps(value)
    if column in _TIME_COLUMNS:
        return value.isoformat()
    return value


def _row_of(record: JobRecord) -> dict[str, Any]:
    return {k: _column_value(k, v) for k, v in record.model_dump().items()}


def _record_of(row: sqlite3.Row) -> JobRecord:
    data = {k: row[k] for k in row.keys() if k != "seq"}
    for column in _JSON_COLUMNS:
        if data[column] is not None:
            data[column] = json.loads(data[column])
    for column in _TIME_COLUMNS:
        if data[column] is not None:
            data[column] = datetime.fromisoformat(data[column])
    return JobRecord.model_validate(data)
