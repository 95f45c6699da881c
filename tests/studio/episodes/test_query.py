"""The library's query (filters, sorting, paging in SQL), label revisions and stale writes, the
test split and the v1 -> v2 index upgrade, on episodes recorded by the real `studio demo` plus
synthetic index rows that reference them."""

from __future__ import annotations

import hashlib
import json
import shutil
import sqlite3
import statistics
import time
from pathlib import Path
from typing import get_args

import pytest
from pydantic import ValidationError

from studio.commands.main import main
from studio.core.validation import validation_error_line
from studio.episodes import EpisodeLibrary, EpisodeQuery, StaleLabels
from studio.episodes.index import INDEX_FILE
from studio.episodes.labels import labels_path
from studio.episodes.query import SortColumn
from studio.episodes.synthetic import SYNTHETIC_PREFIX, fill_index

STEPS = 12  # conftest.py DEMO_STEPS: the demo episodes' length
SYNTHETIC_ROWS = 1500


@pytest.fixture(scope="module")
def big(tmp_path_factory, demo_folder):
    """The demo episodes plus SYNTHETIC_ROWS synthetic rows, in one open library (read only)."""
    folder = tmp_path_factory.mktemp("big")
    shutil.copytree(demo_folder, folder, dirs_exist_ok=True)
    library = EpisodeLibrary(folder)
    fill_index(library, SYNTHETIC_ROWS)
    yield library
    library.close()


def _digests(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and INDEX_FILE not in p.name}


def _all_ids(library: EpisodeLibrary, query: EpisodeQuery) -> tuple[list[str], int]:
    """Every match of ``query``, page after page (pages of ``query.limit``)."""
    ids: list[str] = []
    offset = query.offset
    while True:
        page = library.query(query.model_copy(update={"offset": offset}))
        ids += [s.id for s in page.episodes]
        offset += query.limit
        if offset >= page.total:
            return ids, page.total


# ------------------------------------------------------------- reference semantics, in Python
def _matches(s, **f) -> bool:
    status = f.get("status", "live")
    if status != "all" and s.deleted != (status == "trashed"):
        return False
    if f.get("source") is not None and s.source != f["source"]:
        return False
    success = {"yes": True, "no": False, "unlabelled": None}
    if f.get("success") is not None and s.labels.success != success[f["success"]]:
        return False
    if f.get("split") is not None and s.labels.split != (None if f["split"] == "none" else f["split"]):
        return False
    if f.get("tag") is not None and f["tag"] not in s.labels.tags:
        return False
    if f.get("bed_height_min_cm") is not None and s.bed_height_cm < f["bed_height_min_cm"]:
        return False
    if f.get("bed_height_max_cm") is not None and s.bed_height_cm > f["bed_height_max_cm"]:
        return False
    return not f.get("text") or f["text"].lower() in s.labels.notes.lower()


def _ascii_fold(text: str) -> str:
    return "".join(c.lower() if "A" <= c <= "Z" else c for c in text)


def _sort_key(s, column: str):
    def nullable(value):
        return (value is not None, value)  # SQL NULLs first ascending
    value = {
        "id": lambda: s.id, "created": lambda: s.created, "source": lambda: s.source,
        "bed_height_cm": lambda: s.bed_height_cm, "steps": lambda: s.steps, "duration_s": lambda: s.duration_s,
        "status": lambda: (s.deleted, s.status), "success": lambda: nullable(s.labels.success),
        "split": lambda: nullable(s.labels.split), "tags": lambda: ",".join(s.labels.tags),
        "notes": lambda: _ascii_fold(s.labels.notes),
    }[column]()
    return value, s.id


def _expected(library: EpisodeLibrary, sort: str = "created", order: str = "asc", **f) -> list[str]:
    chosen = sorted((s for s in library.list(deleted=None) if _matches(s, **f)), key=lambda s: _sort_key(s, sort))
    ids = [s.id for s in chosen]
    return ids[::-1] if order == "desc" else ids


# --------------------------------------------------------------------------------- filters
def test_the_synthetic_rows_cover_every_filter_value_and_reference_real_files(big):
    everything = big.list(deleted=None)
    assert len(everything) == SYNTHETIC_ROWS + 4
    synthetic = [s for s in everything if s.id.startswith(SYNTHETIC_PREFIX)]
    assert {s.labels.success for s in synthetic} == {True, False, None}
    assert {s.labels.split for s in synthetic} == {None, "train", "validation", "test"}
    assert any(s.deleted for s in synthetic) and any(not s.deleted for s in synthetic)
    real_files = {s.file for s in everything if not s.id.startswith(SYNTHETIC_PREFIX)}
    assert {s.file for s in synthetic} == real_files
    one = synthetic[7]
    assert big.read(one.id).joint_angles_rad.shape == (STEPS, 14)  # its template's arrays


FILTERS = [
    {}, {"source": "gizmo"}, {"source": "scripted"}, {"source": "nobody"},
    {"success": "yes"}, {"success": "no"}, {"success": "unlabelled"},
    {"split": "train"}, {"split": "validation"}, {"split": "test"}, {"split": "none"},
    {"tag": "slip"}, {"tag": "dagger:3"}, {"tag": "hard_mode"}, {"tag": "hard"}, {"tag": "v1.2"},
    {"bed_height_min_cm": 60.0}, {"bed_height_max_cm": 59.0}, {"bed_height_min_cm": 59.0, "bed_height_max_cm": 59.0},
    {"bed_height_min_cm": 58.5, "bed_height_max_cm": 65.25},
    {"status": "trashed"}, {"status": "all"},
    {"text": "slip"}, {"text": "GOOD lift"}, {"text": "%"}, {"text": "_"}, {"text": "10%"}, {"text": "1_%"},
    {"text": "t_w"}, {"text": "lef_"}, {"text": "lift onset"},
    {"source": "policy", "success": "no", "split": "none", "tag": "clean", "status": "all", "bed_height_min_cm": 60.0},
]


@pytest.mark.parametrize("filters", FILTERS, ids=lambda f: ",".join(f"{k}={v}" for k, v in f.items()) or "none")
def test_each_filter_matches_exactly_what_its_definition_says(big, filters):
    ids, total = _all_ids(big, EpisodeQuery(**filters, limit=500))
    assert ids == _expected(big, **filters)
    assert total == len(ids)


def test_percent_and_underscore_in_the_text_are_literal_and_case_is_ignored(big):
    notes = {s.id: s.labels.notes for s in big.list(deleted=None)}
    percent, _ = _all_ids(big, EpisodeQuery(text="%", status="all", limit=500))
    assert percent and all("%" in notes[i] for i in percent)
    assert len(percent) < len(notes) / 4  # not every episode, as an unescaped % would match
    assert _all_ids(big, EpisodeQuery(text="1_%", status="all", limit=500))[0] == []  # would match "10% more"
    assert _all_ids(big, EpisodeQuery(text="lef_", status="all", limit=500))[0] == []  # would match "left_wrist"
    assert _all_ids(big, EpisodeQuery(text="good_lift", status="all", limit=500))[0] == []  # would match "Good lift"
    underscore, _ = _all_ids(big, EpisodeQuery(text="T_WRIST", status="all", limit=500))
    assert underscore and all("left_wrist" in notes[i] for i in underscore)


def test_the_menus_list_every_source_and_tag_of_the_library(big):
    page = big.query(EpisodeQuery(source="gizmo", limit=1))
    everything = big.list(deleted=None)
    assert page.sources == sorted({s.source for s in everything})
    assert page.tags == sorted({t for s in everything for t in s.labels.tags})
    assert "scripted" in page.sources and len(page.episodes) == 1


def test_the_menus_follow_changes_made_here_and_by_another_process(data, tmp_path):
    with EpisodeLibrary(data) as server, EpisodeLibrary(data) as cli:  # two connections to one index
        episode = server.list()[0]
        assert "fresh" not in server.query().tags
        cli.label(episode.id, tags=("fresh",))
        assert "fresh" in server.query().tags
        server.label(episode.id, tags=("fresher",))
        assert "fresh" not in server.query().tags and "fresher" in server.query().tags
    with EpisodeLibrary(tmp_path / "empty") as empty:
        page = empty.query()
        assert (page.total, page.episodes, page.sources, page.tags) == (0, [], [], [])


# --------------------------------------------------------------------------------- sorting
@pytest.mark.parametrize("order", ["asc", "desc"])
@pytest.mark.parametrize("sort", get_args(SortColumn))
def test_sorting_by_each_column_in_each_direction_with_ties_broken_by_id(big, sort, order):
    ids, _ = _all_ids(big, EpisodeQuery(sort=sort, order=order, status="all", limit=500))
    assert ids == _expected(big, sort=sort, order=order, status="all")
    live, _ = _all_ids(big, EpisodeQuery(sort=sort, order=order, success="yes", limit=500))
    assert live == _expected(big, sort=sort, order=order, success="yes")


def test_status_sorts_live_before_trashed(big):
    ids, _ = _all_ids(big, EpisodeQuery(sort="status", status="all", limit=500))
    deleted = [big.get(i).deleted for i in ids]
    assert deleted == sorted(deleted) and True in deleted and False in deleted


# ---------------------------------------------------------------------------------- paging
@pytest.mark.parametrize("limit", [1, 7, 50, 500])
def test_pages_are_disjoint_and_together_complete(big, limit):
    query = EpisodeQuery(split="none", sort="bed_height_cm", order="desc", limit=limit)
    expected = _expected(big, split="none", sort="bed_height_cm", order="desc")
    pages = []
    for offset in range(0, len(expected), limit):
        page = big.query(query.model_copy(update={"offset": offset}))
        assert (page.total, page.offset, page.limit) == (len(expected), offset, limit)
        assert len(page.episodes) == min(limit, len(expected) - offset)
        pages.append([s.id for s in page.episodes])
        if len(pages) > 40:
            break
    flat = [i for p in pages for i in p]
    assert len(flat) == len(set(flat))
    assert flat == expected[:len(flat)]
    beyond = big.query(query.model_copy(update={"offset": len(expected) + 5}))
    assert beyond.episodes == [] and beyond.total == len(expected)


# ------------------------------------------------------------------------------ bad queries
@pytest.mark.parametrize("fields,message", [
    ({"bed_height_min_cm": 70.0, "bed_height_max_cm": 60.0}, "min 70 cm is above max 60 cm"),
    ({"limit": 0}, "limit"), ({"limit": 501}, "limit"), ({"offset": -1}, "offset"),
    ({"sort": "password"}, "sort"), ({"order": "up"}, "order"), ({"success": "maybe"}, "success"),
    ({"split": "holdout"}, "split"), ({"status": "deleted"}, "status"), ({"tag": "two words"}, "invalid tag"),
    ({"limit": "50"}, "limit"), ({"bed_height_min_cm": float("nan")}, "finite"), ({"sql": "1; DROP"}, "sql"),
])
def test_bad_queries_are_refused_in_one_line(fields, message):
    with pytest.raises(ValidationError) as caught:
        EpisodeQuery(**fields)
    line = validation_error_line(caught.value)
    assert message in line and "\n" not in line


# ------------------------------------------------------------------- revisions, stale writes
def test_every_label_change_adds_one_to_the_revision_kept_in_the_sidecar(data):
    with EpisodeLibrary(data) as library:
        first = library.list()[0]
        assert first.labels_revision == 1  # `studio demo` labelled it once
        after = library.label(first.id, notes="looks fine", expected_revision=1)
        assert after.labels_revision == 2 and after.labels.notes == "looks fine"
        again = library.label(first.id, split="test")
        assert again.labels_revision == 3 and again.labels.split == "test" and again.labels.notes == "looks fine"
        assert library.get(first.id).labels_revision == 3
        assert library.query(EpisodeQuery(split="test")).episodes[0].labels_revision == 3
    sidecar = json.loads(labels_path(data / first.file).read_text())
    assert sidecar["version"] == 1 and sidecar["revision"] == 3 and sidecar["labels"]["split"] == "test"


def test_a_stale_revision_is_refused_in_one_line_and_changes_nothing(data):
    with EpisodeLibrary(data) as browser_a, EpisodeLibrary(data) as browser_b:  # two connections, as two processes
        episode = browser_a.list()[0]
        browser_a.label(episode.id, success=False, expected_revision=episode.labels_revision)
        before = _digests(data)
        with pytest.raises(StaleLabels) as caught:
            browser_b.label(episode.id, success=True, notes="overwrite?", expected_revision=episode.labels_revision)
        message = str(caught.value)
        assert "\n" not in message and "changed meanwhile" in message
        assert f"current revision {episode.labels_revision + 1}, yours {episode.labels_revision}" in message
        assert _digests(data) == before
        for library in (browser_a, browser_b):
            kept = library.get(episode.id)
            assert kept.labels.success is False and kept.labels_revision == episode.labels_revision + 1


def test_a_refused_label_value_changes_neither_labels_nor_revision(data):
    with EpisodeLibrary(data) as library:
        episode = library.list()[0]
        before = _digests(data)
        with pytest.raises(ValueError):
            library.label(episode.id, phase_boundary_step=STEPS, expected_revision=episode.labels_revision)
        with pytest.raises(ValidationError):
            library.label(episode.id, revision=7)  # not a label
        assert _digests(data) == before and library.get(episode.id) == episode


def test_the_revision_survives_reindex_a_lost_index_and_trash_and_restore(data):
    with EpisodeLibrary(data) as library:
        episode = library.list()[1]
        library.label(episode.id, tags=("night",))
        library.label(episode.id, split="validation")
        revision = episode.labels_revision + 2
        assert library.reindex() == 4
        assert library.get(episode.id).labels_revision == revision
        library.delete(episode.id)
        trashed = library.get(episode.id)
        assert trashed.deleted and trashed.labels_revision == revision and trashed.labels.tags == ("night",)
        library.restore(episode.id)
        assert library.get(episode.id).labels_revision == revision
    (data / INDEX_FILE).unlink()
    with EpisodeLibrary(data) as library:
        restored = library.get(episode.id)
        assert restored.labels_revision == revision and restored.labels.split == "validation"
        with pytest.raises(StaleLabels):
            library.label(episode.id, notes="late", expected_revision=revision - 1)


def test_a_sidecar_written_before_revisions_reads_as_revision_0(data):
    with EpisodeLibrary(data) as library:
        episode = library.list()[0]
    sidecar = labels_path(data / episode.file)
    content = json.loads(sidecar.read_text())
    del content["revision"]
    sidecar.write_text(json.dumps(content))
    with EpisodeLibrary(data) as library:
        old = library.get(episode.id)
        assert old.labels_revision == 0 and old.labels == episode.labels
        assert library.label(episode.id, notes="x", expected_revision=0).labels_revision == 1


# ------------------------------------------------------------------------- index upgrade
_V1_SCHEMA = """
CREATE TABLE episodes (
    id TEXT PRIMARY KEY, file TEXT NOT NULL, created TEXT NOT NULL, duration_s REAL NOT NULL,
    steps INTEGER NOT NULL, bed_height_cm REAL NOT NULL, source TEXT NOT NULL, seed INTEGER,
    operator TEXT NOT NULL DEFAULT '', software_version TEXT NOT NULL DEFAULT '', model_hash TEXT,
    status TEXT NOT NULL CHECK (status IN ('complete', 'recovered')), deleted INTEGER NOT NULL DEFAULT 0,
    size_bytes INTEGER NOT NULL, mtime_ns INTEGER NOT NULL, success INTEGER, phase_boundary_step INTEGER,
    notes TEXT NOT NULL DEFAULT '', split TEXT CHECK (split IN ('train', 'validation')),
    tags TEXT NOT NULL DEFAULT '[]'
);
CREATE INDEX episodes_created ON episodes (created);
PRAGMA user_version=1;
"""


def test_a_version_1_index_is_rebuilt_as_version_2_with_the_labels_of_the_sidecars(data):
    with EpisodeLibrary(data) as library:
        episodes = library.list()
        library.label(episodes[0].id, notes="kept by the sidecar", split="validation")
        library.delete(episodes[3].id)
        expected = {s.id: s for s in library.list(deleted=None)}
    (data / INDEX_FILE).unlink()
    for suffix in ("-wal", "-shm"):
        (data / (INDEX_FILE + suffix)).unlink(missing_ok=True)
    old = sqlite3.connect(data / INDEX_FILE)
    old.executescript(_V1_SCHEMA)
    for s in expected.values():  # what v1 held: the same files, stale labels, no revision column
        stat = (data / s.file).stat()
        old.execute("INSERT INTO episodes (id, file, created, duration_s, steps, bed_height_cm, source, status, "
                    "deleted, size_bytes, mtime_ns, notes, split) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                    (s.id, s.file, s.created.isoformat(), s.duration_s, s.steps, s.bed_height_cm, s.source, s.status,
                     int(s.deleted), stat.st_size, stat.st_mtime_ns, "stale v1 notes", "train"))
    old.commit()
    old.close()

    with EpisodeLibrary(data) as library:
        assert library.warnings == []
        upgraded = {s.id: s for s in library.list(deleted=None)}
        assert upgraded == expected  # labels, revisions and trash state from the files and sidecars
        assert library.label(episodes[1].id, split="test").labels.split == "test"  # the new CHECK
        assert [s.id for s in library.query(EpisodeQuery(split="test")).episodes] == [episodes[1].id]
    db = sqlite3.connect(data / INDEX_FILE)
    assert db.execute("PRAGMA user_version").fetchone()[0] == 2
    assert "labels_revision" in [r[1] for r in db.execute("PRAGMA table_info(episodes)")]
    db.close()


# ------------------------------------------------------------------------- synthetic rows
def test_synthetic_rows_are_index_only_and_a_refresh_drops_them(data):
    with EpisodeLibrary(data) as library:
        ids = fill_index(library, 30, seed=3)
        assert len(ids) == 30 and library.query(EpisodeQuery(status="all")).total == 34
        library.refresh()
        assert library.query(EpisodeQuery(status="all")).total == 4
    with EpisodeLibrary(data) as library, pytest.raises(ValueError, match="no episode to reference"):
        fill_index(library, 3, templates=[])


def test_a_filtered_page_of_10000_rows_is_answered_by_the_index(data, capsys):
    """Prints the timing for the record (the 2-core machine is shared: no assertion on it)."""
    with EpisodeLibrary(data) as library:
        started = time.perf_counter()
        fill_index(library, 10_000)
        fill_s = time.perf_counter() - started
        queries = {
            "default page": EpisodeQuery(),
            "source+success, by bed desc": EpisodeQuery(source="gizmo", success="yes", sort="bed_height_cm",
                                                        order="desc"),
            "tag, by notes": EpisodeQuery(tag="slip", sort="notes"),
            "text, by tags, page 3": EpisodeQuery(text="lift", sort="tags", offset=100),
            "bed range + no split, by success": EpisodeQuery(bed_height_min_cm=60.0, bed_height_max_cm=65.0,
                                                             split="none", sort="success"),
            "offset 9000, by duration": EpisodeQuery(offset=9000, sort="duration_s"),
            "all statuses, by created desc": EpisodeQuery(status="all", order="desc"),
        }
        lines = [f"fill_index 10000 rows: {fill_s:.2f} s"]
        for name, query in queries.items():
            times_ms = []
            for _ in range(20):
                started = time.perf_counter()
                page = library.query(query)
                times_ms.append((time.perf_counter() - started) * 1000)
            assert page.total == len(_expected(library, **query.model_dump(exclude={"offset", "limit"})))
            assert len(page.episodes) == min(50, max(page.total - query.offset, 0))
            times_ms.sort()
            lines.append(f"{name:36s} total {page.total:5d}  p50 {statistics.median(times_ms):5.1f} ms  "
                         f"p95 {times_ms[18]:5.1f} ms")
    with capsys.disabled():
        print("\n" + "\n".join(lines))


# ------------------------------------------------------------------------------ the CLI
def _cli(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def _cli_list(capsys, folder: Path, *filters: str) -> dict:
    code, out, err = _cli(capsys, "episodes", "list", "--json", "--data", str(folder), *filters)
    assert code == 0, err
    return json.loads(out)


@pytest.fixture
def labelled(data, capsys) -> tuple[Path, list[str]]:
    """The demo copy labelled through the CLI: 0 failed/test/night/"50% done_ok", 1 validation/unjudged,
    2 successful, 3 in the trash."""
    ids = [e["id"] for e in _cli_list(capsys, data)["episodes"]]
    for argv in (["label", ids[0], "--success", "no", "--split", "test", "--tag", "night", "--notes", "50% done_ok"],
                 ["label", ids[1], "--split", "validation", "--success", "unset"],
                 ["label", ids[2], "--success", "yes"], ["delete", ids[3]]):
        assert _cli(capsys, "episodes", *argv, "--data", str(data))[0] == 0
    return data, ids


@pytest.mark.parametrize("filters,expected", [
    ([], [0, 1, 2]), (["--success", "no"], [0]), (["--success", "yes"], [2]), (["--success", "unlabelled"], [1]),
    (["--split", "test"], [0]), (["--split", "validation"], [1]), (["--split", "none"], [2]),
    (["--tag", "night"], [0]), (["--tag", "nigh"], []), (["--bed-min", "60", "--bed-max", "70"], [1]),
    (["--bed-max", "59"], [0]), (["--trashed"], [3]), (["--deleted"], [3]), (["--all"], [0, 1, 2, 3]),
    (["--text", "50%"], [0]), (["--text", "DONE_OK"], [0]), (["--text", "5_%"], []), (["--text", "done ok"], []),
    (["--source", "scripted"], [0, 1, 2]), (["--source", "gizmo"], []),
    (["--sort", "bed_height_cm", "--desc"], [2, 1, 0]), (["--sort", "split"], [2, 0, 1]),
    (["--sort", "id", "--desc", "--all", "--limit", "2", "--offset", "1"], None),
    (["--limit", "2"], [0, 1]), (["--offset", "1"], [1, 2]), (["--offset", "5"], []),
])
def test_list_filters_sorts_and_pages_through_the_same_query(labelled, capsys, filters, expected):
    folder, ids = labelled
    document = _cli_list(capsys, folder, *filters)
    got = [e["id"] for e in document["episodes"]]
    if expected is None:  # sorted by id, descending: the 2nd and 3rd of the four
        expected_ids = sorted(ids, reverse=True)[1:3]
    else:
        expected_ids = [ids[i] for i in expected]
    assert got == expected_ids
    unpaged = [a for k, a in enumerate(filters)
               if a not in ("--limit", "--offset") and (k == 0 or filters[k - 1] not in ("--limit", "--offset"))]
    assert document["total"] == len(_cli_list(capsys, folder, *unpaged)["episodes"])
    for entry in document["episodes"]:
        assert entry["labels_revision"] >= 1 and Path(entry["file"]).is_file()


def test_list_json_reports_the_total_of_a_page_and_each_labels_revision(labelled, capsys):
    folder, ids = labelled
    document = _cli_list(capsys, folder, "--limit", "1", "--offset", "1")
    assert document["total"] == 3 and [e["id"] for e in document["episodes"]] == [ids[1]]
    first = _cli_list(capsys, folder, "--split", "test")["episodes"][0]
    assert first["labels_revision"] == 2  # `studio demo` labelled it, then the CLI once
    assert first["labels"] == {"success": False, "phase_boundary_step": first["labels"]["phase_boundary_step"],
                               "notes": "50% done_ok", "split": "test", "tags": ["night"]}


def test_list_text_output_says_which_part_of_the_matches_it_shows(labelled, capsys):
    folder, ids = labelled
    code, out, _ = _cli(capsys, "episodes", "list", "--data", str(folder), "--limit", "2")
    assert code == 0 and ids[0] in out and ids[2] not in out and "showing 1-2 of 3" in out
    code, out, _ = _cli(capsys, "episodes", "list", "--data", str(folder), "--source", "gizmo")
    assert code == 0 and "no episodes match the filters" in out


@pytest.mark.parametrize("filters,message", [
    (["--bed-min", "70", "--bed-max", "60"], "--bed-min/--bed-max: bed height range is empty"),
    (["--limit", "0"], "--limit:"), (["--limit", "501"], "--limit:"), (["--offset", "-1"], "--offset:"),
    (["--tag", "two words"], "--tag: invalid tag"),
])
def test_bad_list_filters_fail_in_one_line_and_change_nothing(labelled, capsys, filters, message):
    folder, _ = labelled
    before = _digests(folder)
    code, out, err = _cli(capsys, "episodes", "list", "--json", "--data", str(folder), *filters)
    assert code == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and err.startswith("studio episodes: error: ") and message in err
    assert _digests(folder) == before


@pytest.mark.parametrize("filters", [["--sort", "password"], ["--success", "maybe"], ["--split", "holdout"]])
def test_unknown_sort_and_choices_are_usage_errors(labelled, capsys, filters):
    folder, _ = labelled
    with pytest.raises(SystemExit) as caught:
        main(["episodes", "list", "--data", str(folder), *filters])
    assert caught.value.code == 2 and "invalid choice" in capsys.readouterr().err


def test_the_test_split_can_be_labelled_and_exported(labelled, capsys, tmp_path):
    folder, ids = labelled
    code, out, err = _cli(capsys, "episodes", "export", "--out", str(tmp_path / "test.npz"), "--split", "test",
                          "--json", "--data", str(folder))
    assert code == 0, err
    assert json.loads(out)["episodes"] == [ids[0]]
