"""The Episodes view's API on a real library of recorded episodes, behind a real server on loopback:
filters and paging, one episode for review, label round trip and stale writes, trash / restore,
images and downloads, export, the 3D replay that holds the live robot still, and refusals."""

from __future__ import annotations

import io
import json

import httpx
import numpy as np
import pytest
from PIL import Image

from studio.commands.main import main as studio_main
from studio.episodes import EpisodeLibrary
from studio.workflows.demo import record_scripted_episodes
from served import serve_studio
from waiting import poll, wait_until

STEPS = 260  # whole demonstrations: reach, insert, lift


@pytest.fixture(scope="module")
def review_server(tmp_path_factory):
    """A server on a library of three scripted demonstrations (59, 65, 71 cm); the 65 cm one unlabelled."""
    data = tmp_path_factory.mktemp("library")
    with EpisodeLibrary(data) as library:
        recorded = record_scripted_episodes(library, 3, bed_heights_cm=(59.0, 65.0, 71.0), seed=3, steps=STEPS)
        ids = [r.id for r in recorded]
        library.label(ids[1], success=None, phase_boundary_step=None)
        library.label(ids[2], tags=("odd_tag", "knee"), notes="palm slipped 50%_of the way")
    server = serve_studio(data)
    server.ids = ids
    server.data = data
    yield server
    server.stop()


@pytest.fixture()
def api(review_server):
    with httpx.Client(base_url=review_server.url, timeout=30.0) as client:
        yield client
        client.post("/api/review/end", headers={"X-Studio-Client": "tester1"})
        holder = client.get("/api/control").json()["holder"]
        if holder:
            client.post("/api/control/release", json={"client_id": holder})


def _ids(page: dict) -> list[str]:
    return [e["id"] for e in page["episodes"]]


def test_the_list_filters_sorts_and_pages_on_the_server(api, review_server):
    ids = review_server.ids
    everything = api.get("/api/episodes").json()
    assert everything["total"] == 3 and _ids(everything) == ids  # oldest first
    assert everything["sources"] == ["scripted"]
    assert _ids(api.get("/api/episodes", params={"bed_height_min_cm": 62, "bed_height_max_cm": 68}).json()) == [ids[1]]
    assert _ids(api.get("/api/episodes", params={"success": "unlabelled"}).json()) == [ids[1]]
    assert set(_ids(api.get("/api/episodes", params={"success": "yes"}).json())) <= {ids[0], ids[2]}
    assert _ids(api.get("/api/episodes", params={"tag": "knee"}).json()) == [ids[2]]
    assert _ids(api.get("/api/episodes", params={"text": "50%_of"}).json()) == [ids[2]]
    assert _ids(api.get("/api/episodes", params={"text": "5_%"}).json()) == []  # wildcards are literal
    by_bed = api.get("/api/episodes", params={"sort": "bed_height_cm", "order": "desc"}).json()
    assert _ids(by_bed) == ids[::-1]
    pages = [api.get("/api/episodes", params={"limit": 2, "offset": o}).json() for o in (0, 2)]
    assert [len(p["episodes"]) for p in pages] == [2, 1] and _ids(pages[0]) + _ids(pages[1]) == ids
    assert all(p["total"] == 3 for p in pages)


@pytest.mark.parametrize("params, field", [
    ({"bed_height_min_cm": 70, "bed_height_max_cm": 60}, "bed"),
    ({"limit": 0}, "limit"),
    ({"sort": "file; DROP TABLE episodes"}, "sort"),
    ({"success": "maybe"}, "success"),
    ({"colour": "red"}, "colour"),
])
def test_bad_filters_are_refused_with_the_field_named(api, params, field):
    response = api.get("/api/episodes", params=params)
    assert response.status_code == 422, response.text
    body = response.json()
    assert field in body["error"] and "\n" not in body["error"]
    assert api.get("/api/episodes").json()["total"] == 3  # nothing dropped


def test_one_episode_opens_with_the_checkers_proposal_plot_arrays_and_images(api, review_server):
    eid = review_server.ids[1]
    detail = api.get(f"/api/episodes/{eid}").json()
    assert detail["summary"]["id"] == eid and detail["summary"]["steps"] == STEPS
    assert detail["has_mannequin_poses"] is True
    proposal = detail["proposal"]
    assert proposal["basis"] == "recorded"
    assert proposal["reaching_success"] is True, proposal["reasons"]
    assert proposal["boundary_step"] is not None and 0 < proposal["boundary_step"] < STEPS
    assert any(ev["type"] == "mode" and ev["value"] == "hard" for ev in detail["events"])

    series = api.get(f"/api/episodes/{eid}/series").json()
    assert series["steps"] == STEPS and series["row"] == list(range(STEPS))
    assert len(series["joint_angles_rad"]) == 14 and all(len(j) == STEPS for j in series["joint_torques_nm"])
    assert series["impedance_hard"][-1] == 1 and series["impedance_hard"][0] == 0
    small = api.get(f"/api/episodes/{eid}/series", params={"max_points": 25}).json()
    assert len(small["row"]) <= 25 and small["row"][-1] == STEPS - 1

    with EpisodeLibrary(review_server.data) as library:
        recorded = library.read(eid)
    for step in (0, 100):
        response = api.get(f"/api/episodes/{eid}/image", params={"step": step, "eye": "left"})
        assert response.status_code == 200 and response.headers["content-type"] == "image/png"
        image = np.asarray(Image.open(io.BytesIO(response.content)))
        assert np.array_equal(image, recorded.images_left[step])
    assert api.get(f"/api/episodes/{eid}/image", params={"step": STEPS}).status_code == 422


def test_labels_round_trip_and_show_in_the_cli(api, review_server, capsys):
    eid = review_server.ids[1]
    revision = api.get(f"/api/episodes/{eid}").json()["summary"]["labels_revision"]
    changed = api.post(f"/api/episodes/{eid}/labels", json={
        "revision": revision, "success": False, "split": "validation", "tags": ["slip"], "notes": "left palm high",
        "phase_boundary_step": 80}).json()
    labels = changed["summary"]["labels"]
    assert labels == {"success": False, "phase_boundary_step": 80, "notes": "left palm high",
                      "split": "validation", "tags": ["slip"]}
    assert changed["summary"]["labels_revision"] == revision + 1
    assert studio_main(["episodes", "list", "--json", "--data", str(review_server.data)]) == 0
    listed = {e["id"]: e for e in json.loads(capsys.readouterr().out)["episodes"]}
    assert listed[eid]["labels"]["success"] is False and listed[eid]["labels"]["split"] == "validation"
    # a field left out stays as it is
    again = api.post(f"/api/episodes/{eid}/labels", json={"revision": revision + 1, "split": "test"}).json()
    assert again["summary"]["labels"]["success"] is False and again["summary"]["labels"]["split"] == "test"


def test_a_stale_label_write_is_refused_and_changes_nothing(api, review_server):
    eid = review_server.ids[0]
    before = api.get(f"/api/episodes/{eid}").json()["summary"]
    first = api.post(f"/api/episodes/{eid}/labels", json={"revision": before["labels_revision"], "notes": "mine"})
    assert first.status_code == 200
    stale = api.post(f"/api/episodes/{eid}/labels", json={"revision": before["labels_revision"], "notes": "theirs"})
    assert stale.status_code == 409
    assert "revision" in stale.json()["error"] and "\n" not in stale.json()["error"]
    now = api.get(f"/api/episodes/{eid}").json()["summary"]
    assert now["labels"]["notes"] == "mine" and now["labels_revision"] == before["labels_revision"] + 1


def test_bad_label_values_are_refused_with_the_field_named(api, review_server):
    eid = review_server.ids[0]
    revision = api.get(f"/api/episodes/{eid}").json()["summary"]["labels_revision"]
    for body, field in (({"split": "holdout"}, "split"), ({"tags": ["no spaces"]}, "tag"),
                        ({"phase_boundary_step": STEPS}, "boundary"), ({"success": "yes"}, "success")):
        response = api.post(f"/api/episodes/{eid}/labels", json={"revision": revision, **body})
        assert response.status_code == 422, (body, response.text)
        assert field in response.json()["error"]
    assert api.get(f"/api/episodes/{eid}").json()["summary"]["labels_revision"] == revision


def test_trash_keeps_the_file_and_restore_brings_the_episode_back(api, review_server):
    eid = review_server.ids[2]
    original = (review_server.data / f"{eid}.mcap").read_bytes()
    trashed = api.post(f"/api/episodes/{eid}/trash").json()["summary"]
    assert trashed["deleted"] is True
    assert (review_server.data / "trash" / f"{eid}.mcap").read_bytes() == original
    assert eid not in _ids(api.get("/api/episodes").json())
    assert _ids(api.get("/api/episodes", params={"status": "trashed"}).json()) == [eid]
    restored = api.post(f"/api/episodes/{eid}/restore").json()["summary"]
    assert restored["deleted"] is False and restored["labels"]["tags"] == ["odd_tag", "knee"]
    assert (review_server.data / f"{eid}.mcap").read_bytes() == original


@pytest.mark.parametrize("path", [
    "/api/episodes/..%2F..%2Fetc%2Fpasswd", "/api/episodes/..%2Fepisodes.sqlite/series",
    "/api/episodes/%2Fetc%2Fpasswd/image?step=0", "/api/episodes/no_such_episode",
    "/api/episodes/no_such_episode/file", "/api/exports/..%2Fepisodes.sqlite",
])
def test_unknown_or_escaping_ids_get_a_clear_4xx(api, path):
    response = api.get(path)
    assert 400 <= response.status_code < 500, (path, response.status_code)
    if response.headers.get("content-type", "").startswith("application/json"):
        assert response.json().get("error") or response.json().get("detail")


def test_posts_on_unknown_or_escaping_ids_change_nothing(api, review_server):
    before = sorted(p.name for p in review_server.data.rglob("*"))
    for path in ("/api/episodes/..%2Fx/labels", "/api/episodes/nope/labels"):
        assert api.post(path, json={"revision": 0, "notes": "x"}).status_code in (400, 404)
    for path in ("/api/episodes/nope/trash", "/api/episodes/..%2F..%2Fx/restore"):
        assert api.post(path).status_code in (400, 404)
    assert sorted(p.name for p in review_server.data.rglob("*")) == before


def test_the_mcap_downloads_and_the_filter_exports_as_npz(api, review_server):
    eid = review_server.ids[0]
    response = api.get(f"/api/episodes/{eid}/file")
    assert response.status_code == 200 and response.content == (review_server.data / f"{eid}.mcap").read_bytes()
    assert eid in response.headers["content-disposition"]
    export = api.post("/api/episodes/export", json={"query": {"bed_height_max_cm": 66.0}, "name": "two"}).json()
    assert export["episodes"] == 2 and export["file"] == "exports/two.npz"
    assert export["steps"] == export["longest_steps"] == STEPS  # one length: nothing cut
    arrays = np.load(io.BytesIO(api.get(export["download_url"]).content))
    assert list(arrays["ids"]) == review_server.ids[:2] and arrays["joints"].shape[:2] == (2, STEPS)
    assert api.post("/api/episodes/export", json={"name": "../escape"}).status_code == 422
    assert api.post("/api/episodes/export", json={"query": {"source": "nobody"}}).status_code == 422


def _state(api) -> dict:
    return api.get("/api/state").json()


def test_a_replay_holds_the_live_robot_still_and_leaving_finds_it_as_it_was(api, review_server):
    me = {"X-Studio-Client": "tester1"}
    eid = review_server.ids[1]
    started = api.post("/api/review/replay", json={"episode_id": eid, "step": 10}, headers=me)
    assert started.status_code == 200, started.text
    held = wait_until(lambda: (s := _state(api))["held_for"] and s, what="the live robot held for review")
    assert held["review"] == {"active": True, "episode_id": eid, "step": 10, "steps": STEPS, "client_id": "tester1"}
    frozen = poll(lambda: _state(api), lambda s: False, timeout_s=0.4)
    assert frozen["step"] == held["step"] and frozen["joint_angles_rad"] == held["joint_angles_rad"]
    refused = api.post("/api/mode", json={"mode": "hard"}, headers=me)
    assert refused.status_code == 409 and "review" in refused.json()["error"]
    assert api.post("/api/review/seek", json={"step": 100}, headers=me).json()["step"] == 100
    assert api.post("/api/review/seek", json={"step": 5}, headers={"X-Studio-Client": "other1"}).status_code == 409
    ended = api.post("/api/review/end", headers=me).json()
    assert ended["active"] is False
    resumed = wait_until(lambda: (s := _state(api))["step"] > held["step"] and s, what="the live robot running again")
    assert resumed["held_for"] is None
    assert np.allclose(resumed["joint_angles_rad"], held["joint_angles_rad"], atol=2e-3)  # holds its pose, no jump


def test_a_replay_is_refused_to_a_watcher_and_while_recording(api, review_server):
    eid = review_server.ids[0]
    api.post("/api/control/take", json={"client_id": "driver1", "label": "driver"})
    watcher = api.post("/api/review/replay", json={"episode_id": eid}, headers={"X-Studio-Client": "watcher1"})
    assert watcher.status_code == 409 and "held by" in watcher.json()["error"]
    api.post("/api/control/release", json={"client_id": "driver1"})
    driver = {"X-Studio-Client": "driver1"}
    assert api.post("/api/record/start", json={"max_steps": None}, headers=driver).status_code == 200
    try:
        recording = api.post("/api/review/replay", json={"episode_id": eid}, headers=driver)
        assert recording.status_code == 409 and "recording" in recording.json()["error"]
    finally:
        api.post("/api/record/stop", headers=driver)
    assert _state(api)["held_for"] is None
