"""The jobs desk: train and evaluate from the page, through the job runner (:mod:`studio.jobs`).

A job is the ``studio`` command line in a child process (its own process group, lower priority,
a thread cap), so a crash in training never reaches the server and the live robot keeps its
deadlines. This desk turns the page's forms into job parameters — checking, before anything
starts, what would make the command fail — and keeps the policies list: the shipped checkpoints
and the best checkpoint of every training job, each with what it was trained on and its last
evaluation.
"""

from __future__ import annotations

import asyncio
import json
import os
import shutil
import statistics
import threading
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

from studio.episodes.library import EpisodeLibrary
from studio.episodes.models import EpisodeSummary
from studio.episodes.query import MAX_PAGE, EpisodeQuery
from studio.jobs import EvalJobParams, JobEvent, JobRecord, JobRunner, JobStore, TrainJobParams, eval_spec, train_spec
from studio.jobs.models import ImproveJobParams
from studio.jobs.specs import improve_spec
from studio.recording.reader import inspect_episode
from studio.server.exceptions import Conflict, StudioServerError
from studio.server.messages import jobs as j

#: the shipped policies (a folder the jobs may read checkpoints from)
SHIPPED_DIR = Path(__file__).resolve().parents[2] / "policy" / "pretrained"
DEFAULT_START = SHIPPED_DIR / "sknet_dagger.pt"
NAMES_FILE = "policies.json"
#: the fine-tune recipe of `studio improve`'s rounds (studio/workflows/headline.py): a few anchored epochs
FINETUNE = {"epochs": 6, "learning_rate": 5e-4, "anchor_weight": 0.05}
SCRATCH_EPOCHS = 400
#: seconds per episode per epoch when no training has run on this machine yet: `studio bench teleop
#: --during-training`'s job on a 2-core AMD EPYC (AVX2, one job thread) took ~2.05 s alone and
#: 1.46-1.70x that beside the serving studio, which is where a job from the page runs
FALLBACK_S_PER_EPISODE_EPOCH = 3.2
MAX_TRAIN_EPISODES = 5000
#: steps of one training sequence (policy.data.SEQUENCE_STEPS, the paper's 13 s episode): shorter episodes cannot train
TRAIN_SEQUENCE_STEPS = 260


class Invalid(StudioServerError):
    status_code = 422


class NotFound(StudioServerError):
    status_code = 404


class JobsHub:
    """Fans job events out to every ``/ws/jobs`` client (from the runner's threads)."""

    def __init__(self) -> None:
        self.queues: set[asyncio.Queue[str]] = set()
        self.loop: asyncio.AbstractEventLoop | None = None

    def publish(self, event: JobEvent) -> None:
        loop = self.loop
        if loop is None or not self.queues:
            return
        text = json.dumps({"type": "job_event", "event": event.model_dump(mode="json")})
        loop.call_soon_threadsafe(self._put, text)

    def _put(self, text: str) -> None:
        for queue in list(self.queues):
            if queue.full():
                queue.get_nowait()  # a stalled client loses its oldest events, not the server its memory
            queue.put_nowait(text)


class JobsDesk:
    """Forms to jobs, the jobs themselves, and the policies list.

    Args:
        library: The episode library (its folder is the jobs' data folder).
        command_prefix: What runs a job (tests put a stand-in here); default ``python -m studio``.
    """

    def __init__(self, library: EpisodeLibrary, command_prefix: list[str] | None = None,
                 describe_checkpoint: Callable[[Path], dict[str, Any]] | None = None) -> None:
        self.library = library
        #: reads a checkpoint's summary (the studio's policies process); None: read here (imports torch)
        self.describe_checkpoint = describe_checkpoint
        self.data_dir = library.data_dir.resolve()
        self.hub = JobsHub()
        self.store = JobStore(self.data_dir)
        self.runner = JobRunner(self.store, self.data_dir, command_prefix=command_prefix, on_event=self.hub.publish)
        self._cameras: dict[tuple[str, int], int] = {}
        self._policy_cache: dict[tuple[str, int, int], dict[str, Any]] = {}
        self._rate_cache: dict[tuple, float | None] = {}  # a finished train job's seconds per episode-epoch
        self._mutex = threading.Lock()

    def start(self) -> None:
        self.runner.start()

    def stop(self) -> None:
        self.runner.shutdown()
        self.store.close()

    # ------------------------------------------------------------ training
    def _selected(self, query: EpisodeQuery) -> list[EpisodeSummary]:
        chosen: list[EpisodeSummary] = []
        base = query.model_copy(update={"status": "live", "limit": MAX_PAGE})
        while True:
            page = self.library.query(base.model_copy(update={"offset": len(chosen)}))
            chosen += page.episodes
            if not page.episodes or len(chosen) >= page.total or len(chosen) > MAX_TRAIN_EPISODES:
                return chosen

    def _image_size(self, summary: EpisodeSummary) -> int:
        key = (summary.id, summary.size_bytes)
        size = self._cameras.get(key)
        if size is None:
            size = inspect_episode(self.data_dir / summary.file).metadata.image_size_px
            self._cameras[key] = size
        return size

    def _start_checkpoint(self, form: j.TrainForm) -> Path | None:
        if form.recipe == "scratch":
            return None
        path = self.resolve_policy(form.start_policy) if form.start_policy else DEFAULT_START
        if not path.is_file():
            raise Invalid(f"start policy {path} does not exist")
        if not zipfile.is_zipfile(path):
            raise Invalid(f"start policy {path.name} is not a policy checkpoint (a .pt file written by studio train)")
        return path

    def plan(self, form: j.TrainForm) -> tuple[j.TrainPlan, TrainJobParams | ImproveJobParams | None]:
        """What ``form`` would run and how long it would take; a refusal says why it cannot run."""
        notes: list[str] = []
        refusal = None
        try:
            start = self._start_checkpoint(form)
        except Invalid as exc:
            start, refusal = None, str(exc)
        query = form.query
        if form.recipe == "interventions":  # the rollouts in which the operator took over
            query = query.model_copy(update={"source": "policy", "tag": "takeover"})
        selected = [s for s in self._selected(query) if s.labels.split != "test"]
        held_for_test = self.library.query(query.model_copy(update={"split": "test", "limit": 1})).total \
            if query.split in (None, "test") else 0
        if held_for_test:
            notes.append(f"{held_for_test} episode(s) labelled test are held out of training and validation")
        validation = [s.id for s in selected if s.labels.split == "validation"]
        train = [s.id for s in selected if s.labels.split != "validation"]
        basis = "labelled" if validation else "none"
        if not validation and form.hold_out and len(train) >= 3:
            validation = train[8::9] or [train[-1]]
            train = [i for i in train if i not in set(validation)]
            basis = "held_out"
            notes.append(f"no episode is labelled validation: {len(validation)} of {len(selected)} held out "
                         "to validate (label some split=validation to choose them)")
        elif not validation:
            notes.append("no validation episodes: the loss reported as best is the training loss")
        if form.recipe == "improve":
            epochs = FINETUNE["epochs"] * form.rounds
        else:
            epochs = form.epochs or (SCRATCH_EPOCHS if form.recipe == "scratch" else FINETUNE["epochs"])
        if refusal is None and form.recipe == "interventions" and not selected:
            refusal = ("no rollouts with takeovers match: run the policy, take over (O) where it goes wrong, "
                       "and its recorded runs are tagged takeover")
        if refusal is None and form.recipe != "improve":
            refusal = self._refusal(selected)
        estimate, estimate_basis = self._estimate(len(train) + len(validation), epochs, form.recipe)
        plan = j.TrainPlan(episodes=len(selected), train_episodes=len(train), validation_episodes=len(validation),
                           validation=basis, epochs=epochs, estimate_s=estimate, estimate_basis=estimate_basis,
                           notes=notes, refusal=refusal)
        if refusal is not None:
            return plan, None
        if form.recipe == "improve":
            return plan, ImproveJobParams(start_checkpoint=str(start), rounds=form.rounds)
        params: dict[str, Any] = {"episodes": train, "validation_episodes": validation or None,
                                  "seed": form.seed, "epochs": epochs}
        if form.recipe in ("finetune", "interventions"):
            params.update(init_checkpoint=str(start), learning_rate=form.learning_rate or FINETUNE["learning_rate"],
                          anchor_weight=FINETUNE["anchor_weight"])
            if form.recipe == "interventions":
                params["imitate"] = "operator"
        else:
            params.update(model=form.model, learning_rate=form.learning_rate)
        return plan, TrainJobParams(**params)

    def _refusal(self, selected: list[EpisodeSummary]) -> str | None:
        if not selected:
            return "no episodes selected: the filter matches none (record some, or widen the filter)"
        if len(selected) > MAX_TRAIN_EPISODES:
            return f"the filter selects over {MAX_TRAIN_EPISODES} episodes; narrow it"
        lengths = sorted({s.steps for s in selected})
        if len(lengths) > 1:
            counts = {n: sum(s.steps == n for s in selected) for n in lengths}
            shown = ", ".join(f"{c} of {n} steps" for n, c in counts.items())
            return f"the episodes differ in length ({shown}): filter to one length"
        if lengths[0] < TRAIN_SEQUENCE_STEPS:
            return (f"the episodes have {lengths[0]} steps; a training sequence is {TRAIN_SEQUENCE_STEPS} "
                    "(record full episodes)")
        sizes = sorted({self._image_size(s) for s in selected})
        if len(sizes) > 1:
            return f"the episodes' cameras differ ({' / '.join(f'{s}x{s}' for s in sizes)} images): filter to one"
        return None

    def _estimate(self, episodes: int, epochs: int, recipe: str) -> tuple[float | None, str]:
        rates = []
        for record in self.store.list(states=["done", "cancelled", "interrupted"], limit=50):
            if record.kind != "train":
                continue
            key = (record.id, record.state, record.ended)  # a finished job's log no longer changes
            if key not in self._rate_cache:  # read each finished job's log once, not at every keystroke
                rows = self.curves(record)
                n = len(record.params.get("episodes") or []) + len(record.params.get("validation_episodes") or [])
                self._rate_cache[key] = (statistics.median(r.get("epoch_s", 0.0) for r in rows) / n
                                         if rows and n else None)
            if self._rate_cache[key] is not None:
                rates.append(self._rate_cache[key])
        if recipe == "improve":
            basis = "the fine-tunes only: each round also records and relabels 120 rollouts (tens of minutes)"
        elif rates:
            basis = f"from {len(rates)} training job(s) on this machine"
        else:
            basis = "rough: no training has run on this machine yet"
        if not episodes:
            return None, basis
        rate = statistics.median(rates) if rates else FALLBACK_S_PER_EPISODE_EPOCH
        return round(rate * episodes * epochs + 15.0, 1), basis  # + start-up (imports, data loading)

    def start_training(self, form: j.TrainForm) -> j.TrainStarted:
        plan, params = self.plan(form)
        if params is None:
            raise Invalid(plan.refusal or "this training cannot run")
        if isinstance(params, ImproveJobParams):
            spec = improve_spec(params, self.data_dir, read_dirs=[SHIPPED_DIR])
        else:
            spec = train_spec(params, self.data_dir, read_dirs=[SHIPPED_DIR])
        record = self.runner.submit(spec.model_copy(update={"params": {**spec.params, "recipe": form.recipe}}))
        return j.TrainStarted(job=record, plan=plan)

    def start_evaluation(self, form: j.EvalForm) -> JobRecord:
        path = self.resolve_policy(form.policy)
        params = EvalJobParams(checkpoint=str(path), trials_per_height=form.trials, bed_heights_cm=form.bed_heights_cm,
                               seed=form.seed)
        return self.runner.submit(eval_spec(params, self.data_dir, read_dirs=[SHIPPED_DIR]))

    # --------------------------------------------------------------- jobs
    def curves(self, record: JobRecord) -> list[dict[str, Any]]:
        path = Path(record.run_dir) / "log.jsonl"
        rows = []
        try:
            for line in path.read_text(encoding="utf-8").splitlines():
                try:
                    rows.append(json.loads(line))
                except ValueError:
                    continue  # a line being written
        except OSError:
            return []
        return rows

    # ----------------------------------------------------------- policies
    def resolve_policy(self, ref: str) -> Path:
        """The checkpoint ``ref`` names: a shipped one, or one inside the data folder.

        Raises:
            Invalid: Anywhere else, or not a ``.pt`` file.
        """
        path = Path(ref)
        resolved = (path if path.is_absolute() else self.data_dir / path).resolve()
        if not resolved.is_file() and not path.is_absolute():
            resolved = (SHIPPED_DIR / path).resolve()
        inside = any(resolved.is_relative_to(folder) for folder in (self.data_dir, SHIPPED_DIR))
        if not inside or resolved.suffix != ".pt":
            raise Invalid(f"{ref!r} is not a policy of this studio (a .pt in the data folder or a shipped one)")
        if not resolved.is_file():
            raise NotFound(f"no policy {ref!r}")
        return resolved

    def _names(self) -> dict[str, str]:
        try:
            return json.loads((self.data_dir / NAMES_FILE).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return {}

    def rename(self, ref: str, name: str) -> j.PolicyInfo:
        path = self.resolve_policy(ref)
        with self._mutex:
            names = self._names()
            names[str(path)] = name
            temp = self.data_dir / f".{NAMES_FILE}.tmp"
            temp.write_text(json.dumps(names, indent=1), encoding="utf-8")
            os.replace(temp, self.data_dir / NAMES_FILE)
        return next(p for p in self.policies().policies if p.path == str(path))

    def trash(self, ref: str) -> None:
        """Move a job's run folder (its checkpoints, log) to ``DATA/trash/runs/``; shipped ones stay."""
        path = self.resolve_policy(ref)
        if path.is_relative_to(SHIPPED_DIR):
            raise Conflict("a shipped policy cannot be deleted")
        run_dir = path.parent
        busy = [r for r in self.store.list(states=["queued", "running"]) if Path(r.run_dir) == run_dir]
        if busy:
            raise Conflict(f"job {busy[0].id} is using {run_dir.name}; cancel it first")
        target = self.data_dir / "trash" / "runs"
        target.mkdir(parents=True, exist_ok=True)
        shutil.move(str(run_dir), str(target / run_dir.name))

    def policies(self) -> j.PolicyList:
        names = self._names()
        jobs = self.store.list(limit=1000)
        evaluations = sorted((r for r in jobs if r.kind == "eval" and r.state == "done" and r.result),
                             key=lambda r: r.ended or r.created, reverse=True)
        found: list[tuple[Path, str, JobRecord | None]] = [(p, "shipped", None) for p in sorted(SHIPPED_DIR.glob("*.pt"))]
        for record in jobs:
            if record.kind in ("train", "improve"):
                for best in sorted(Path(record.run_dir).glob("**/best.pt"))[-1:]:
                    if best.is_file() and all(best != f[0] for f in found):
                        found.append((best, "job", record))
        out = []
        for path, origin, record in found:
            info = self._checkpoint_info(path)
            last = next((r for r in evaluations if Path(r.params.get("checkpoint", "")) == path), None)
            default = path.stem if origin == "shipped" else f"{record.id} {record.params.get('recipe', 'train')}"
            out.append(j.PolicyInfo(path=str(path), name=names.get(str(path), default), origin=origin,
                                    job_id=record.id if record else None,
                                    recipe=record.params.get("recipe") if record else "shipped",
                                    last_evaluation=last.result if last else None,
                                    last_evaluation_job=last.id if last else None, **info))
        return j.PolicyList(policies=out)

    def _checkpoint_info(self, path: Path) -> dict[str, Any]:
        stat = path.stat()
        key = (str(path), stat.st_size, stat.st_mtime_ns)
        cached = self._policy_cache.get(key)
        if cached is not None:
            return cached
        try:
            if self.describe_checkpoint is not None:  # read in the policies' process: no torch here
                info = self.describe_checkpoint(path)
            else:
                from policy.checkpoint import checkpoint_summary

                info = checkpoint_summary(path)
        except Exception as exc:  # noqa: BLE001 - an unreadable file is listed with its reason
            info = {"error": f"cannot read it: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}"}
        self._policy_cache[key] = info
        return info
