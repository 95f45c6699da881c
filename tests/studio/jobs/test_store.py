"""The jobs table shares the library's SQLite file with the episode index: each keeps its own schema
version, and the index rebuilding its cache never drops the jobs."""

from __future__ import annotations

import sqlite3

import pytest

from studio.episodes.index import _SCHEMA_VERSION as INDEX_SCHEMA

from studio.episodes import EpisodeLibrary
from studio.jobs import JobSpec, JobStore, JobStoreError, UnknownJob


def a_spec(data_dir, name="one") -> JobSpec:
    run_dir = data_dir / "runs" / name
    return JobSpec(kind="train", args=["train", f"--out={run_dir}"], run_dir=str(run_dir), params={"epochs": 2})


def user_version(path) -> int:
    with sqlite3.connect(path) as db:
        return db.execute("PRAGMA user_version").fetchone()[0]


def test_jobs_are_kept_in_the_library_file_in_submission_order_and_read_back_whole(tmp_path):
    with JobStore(tmp_path) as store:
        first = store.add(a_spec(tmp_path, "one"))
        second = store.add(a_spec(tmp_path, "two"))
        store.update(first.id, state="running", pid=123, progress={"step": 1, "eta_s": 2.5})
    assert store.path == tmp_path / "episodes.sqlite"
    with JobStore(tmp_path) as store:
        assert [r.id for r in store.list()] == [second.id, first.id]  # newest first
        assert store.next_queued().id == second.id  # first in, first out
        record = store.get(first.id)
        assert record.state == "running" and record.pid == 123 and record.progress == {"step": 1, "eta_s": 2.5}
        assert record.params == {"epochs": 2} and record.args == first.args and record.created == first.created
        assert [r.id for r in store.list(states=["running"])] == [first.id]
        assert store.update(second.id, only_if=["running"], state="done") is None  # it was queued
        assert store.get(second.id).state == "queued"
        with pytest.raises(UnknownJob, match="no job 'nope'"):
            store.get("nope")


def test_the_episode_index_keeps_its_user_version_and_never_drops_the_jobs(tmp_path):
    with JobStore(tmp_path) as store:
        job = store.add(a_spec(tmp_path))
    assert user_version(tmp_path / "episodes.sqlite") == 0  # the jobs table's version is in jobs_meta
    with EpisodeLibrary(tmp_path) as library:
        library.reindex()
    assert user_version(tmp_path / "episodes.sqlite") == INDEX_SCHEMA
    with sqlite3.connect(tmp_path / "episodes.sqlite") as db:  # an index of another version: rebuilt
        db.execute("PRAGMA user_version = 99")
    with EpisodeLibrary(tmp_path) as library:
        assert library.list() == []
    with JobStore(tmp_path) as store:
        assert store.get(job.id).run_dir == job.run_dir
    assert user_version(tmp_path / "episodes.sqlite") == INDEX_SCHEMA


def test_a_jobs_table_of_a_newer_studio_is_refused_and_left_as_it_is(tmp_path):
    with JobStore(tmp_path) as store:
        job = store.add(a_spec(tmp_path))
    with sqlite3.connect(tmp_path / "episodes.sqlite") as db:
        db.execute("UPDATE jobs_meta SET value = '7' WHERE key = 'schema_version'")
    with pytest.raises(JobStoreError, match="version 7, newer than this studio's"):
        JobStore(tmp_path)
    with sqlite3.connect(tmp_path / "episodes.sqlite") as db:
        assert db.execute("SELECT id FROM jobs").fetchall() == [(job.id,)]


def test_a_file_that_is_not_a_database_is_one_clear_error(tmp_path):
    (tmp_path / "episodes.sqlite").write_bytes(b"not a database at all" * 100)
    with pytest.raises(JobStoreError, match="cannot open the jobs table in .*episodes.sqlite"):
        JobStore(tmp_path)
