"""`studio bench library --json`: the Episodes view's reads on a library of 10 000 episodes.

Records two real 260-step scripted demonstrations, serves them on loopback (``studio serve`` in
its own process: HTTP, control thread, viser, the live robot running), adds synthetic index rows that reference those two files until
the library holds ``episodes`` (:func:`studio.episodes.synthetic.fill_index`), then times what
the view asks for, as a browser asks for it, through the API:

* ``list``: a filtered, sorted page of 50 (filters, sort and offset drawn at random);
* ``open``: one episode opened for review, its metadata (with the checker's proposal) and its
  plot arrays, each a different episode so nothing is served from the review cache;
* ``frame``: one eye image at a random step of a random episode.

Times are wall-clock milliseconds per request on the client, so they include the HTTP round trip.
"""

from __future__ import annotations

import random
import tempfile
import time
from pathlib import Path

import numpy as np

from studio.bench.serving import served
from studio.core.progress import progress
from studio.episodes.index import INDEX_FILE, EpisodeIndex
from studio.episodes.library import EpisodeLibrary
from studio.episodes.query import EpisodeQuery
from studio.episodes.synthetic import fill_index
from studio.workflows.demo import record_scripted_episodes

EPISODES = 10_000
LIST_REQUESTS = 200
OPEN_REQUESTS = 40
FRAME_REQUESTS = 200
_SORTS = ("created", "bed_height_cm", "source", "steps", "success", "split", "notes", "id")


def _ms(samples: list[float], q: float) -> float:
    return round(float(np.percentile(np.asarray(samples) * 1e3, q)), 2)


def _list_params(rng: random.Random, total: int) -> dict:
    params: dict = {"limit": 50, "sort": rng.choice(_SORTS), "order": rng.choice(("asc", "desc"))}
    if rng.random() < 0.6:
        params["success"] = rng.choice(("yes", "no", "unlabelled"))
    if rng.random() < 0.5:
        params["source"] = rng.choice(("scripted", "gizmo", "policy"))
    if rng.random() < 0.4:
        low = rng.randint(54, 68)
        params.update(bed_height_min_cm=low, bed_height_max_cm=low + rng.randint(2, 6))
    if rng.random() < 0.3:
        params["split"] = rng.choice(("train", "validation", "test", "none"))
    if rng.random() < 0.2:
        params["text"] = rng.choice(("lift", "10%", "operator"))
    params["offset"] = rng.choice((0, 0, 50, 500, total // 3))
    return params


def run(episodes: int = EPISODES, seed: int = 0, json_output: bool = False) -> dict:
    """Measure list / open / frame on a library of ``episodes`` indexed episodes; returns the figures."""
    rng = random.Random(seed)
    with tempfile.TemporaryDirectory(prefix="studio-bench-library-") as tmp:
        data = Path(tmp) / "episodes"
        with EpisodeLibrary(data) as library:
            record_scripted_episodes(library, 2, bed_heights_cm=(59.0, 71.0), seed=seed)
            real = library.list()
        with served(data, Path(tmp) / "serve.log") as (api, _):
            # the synthetic rows go in once the server has opened the library (opening drops rows
            # without files of their own); the server reads them from the same SQLite file
            index = EpisodeIndex(data / INDEX_FILE)
            try:
                ids = [s.id for s in real] + fill_index(index, episodes - len(real), templates=real, seed=seed)
                total = index.query(EpisodeQuery(status="all", limit=1)).total
            finally:
                index.close()
            api.get("/api/episodes")  # warm: the first request pays for imports
            lists, opens, frames = [], [], []
            for _ in progress(range(LIST_REQUESTS), desc="list", json_output=json_output):
                params = _list_params(rng, episodes)
                start = time.perf_counter()
                api.get_bytes("/api/episodes", params)
                lists.append(time.perf_counter() - start)
            for eid in progress(rng.sample(ids, OPEN_REQUESTS), desc="open", json_output=json_output):
                start = time.perf_counter()
                api.get_bytes(f"/api/episodes/{eid}")
                api.get_bytes(f"/api/episodes/{eid}/series")
                opens.append(time.perf_counter() - start)
            steps = real[0].steps
            for _ in progress(range(FRAME_REQUESTS), desc="frame", json_output=json_output):
                eid, step = rng.choice(ids), rng.randrange(steps)
                start = time.perf_counter()
                api.get_bytes(f"/api/episodes/{eid}/image", {"step": step, "eye": "left"})
                frames.append(time.perf_counter() - start)
    return {
        "episodes": total, "episode_steps": steps,
        "list_ms_p50": _ms(lists, 50), "list_ms_p95": _ms(lists, 95),
        "open_ms_p50": _ms(opens, 50), "open_ms_p95": _ms(opens, 95),
        "frame_ms_p50": _ms(frames, 50), "frame_ms_p95": _ms(frames, 95),
        "targets": {"list_ms_p95": 50, "open_ms_p95": 150, "frame_ms_p95": 20},
        "requests": {"list": LIST_REQUESTS, "open": OPEN_REQUESTS, "frame": FRAME_REQUESTS},
    }
