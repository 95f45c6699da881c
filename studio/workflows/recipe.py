"""Recipes: a list of named steps, each one or a few `studio` commands run as child processes.

A recipe runs in its own folder (``OUT``). A finished step leaves a marker ``OUT/.steps/NAME``,
so running the recipe again goes on after the last finished step; a training cut off in the
middle goes on from its last finished epoch (``studio train --resume``) or, where it cannot
(its episodes changed since), starts over. Each step's child output goes to
``OUT/logs/NAME.log``, so the recipe's own output stays one line per step.

Steps run ``studio`` verbs as child processes rather than calling library functions, so the job
runner can start the same commands and a recipe does not depend on where those functions live.
The child command is ``python -m studio`` of this interpreter, or the command line in
``$STUDIO_RECIPE_COMMAND`` (split like a shell does; tests put a stand-in there).
"""

from __future__ import annotations

import json
import os
import shlex
import shutil
import subprocess
import sys
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ValidationError

from studio.workflows.exceptions import RecipeError

COMMAND_ENV = "STUDIO_RECIPE_COMMAND"
STEPS_DIR = ".steps"  # markers of finished steps (the bash pipelines' layout, so their runs go on here)
LOGS_DIR = "logs"
IDENTITY_FILE = "recipe.json"  # in STEPS_DIR: which recipe, with which settings, made the folder
# A Ctrl-C on the terminal reaches the child too; it gets this long to finish writing a checkpoint.
INTERRUPT_GRACE_S = 30.0


def studio_command() -> list[str]:
    """The command line a step's ``studio VERB ...`` runs as: ``$STUDIO_RECIPE_COMMAND`` or
    ``python -m studio`` of this interpreter."""
    given = os.environ.get(COMMAND_ENV, "").strip()
    return shlex.split(given) if given else [sys.executable, "-m", "studio"]


class StepRecord(BaseModel):
    """One finished step, as ``--json`` prints it."""

    event: Literal["step"] = "step"
    step: str
    index: int  # 1-based, of ``steps``
    steps: int
    ran: bool  # False: finished in an earlier run, skipped
    seconds: float


class RecipeSummary(BaseModel):
    """The finished recipe, as ``--json`` prints it last."""

    event: Literal["done"] = "done"
    recipe: str
    out: str
    steps: int
    ran: int
    skipped: int
    seconds: float
    checkpoint: str  # the policy the recipe made
    evaluate: str  # the command that evaluates it


class RecipeIdentity(BaseModel):
    """What made a recipe folder: a rerun with other settings would mix two recipes' steps."""

    recipe: str
    settings: dict[str, str]


class StepRunner:
    """Runs a recipe's child commands in its folder and keeps their output in ``OUT/logs``."""

    def __init__(self, out_dir: Path, command: Sequence[str], log: Callable[[str], None]) -> None:
        self.out_dir = out_dir
        self.command = list(command)
        self.log = log
        self._step = ""

    def begin(self, step: str) -> None:
        self._step = step

    @property
    def log_path(self) -> Path:
        return self.out_dir / LOGS_DIR / f"{self._step}.log"

    def studio(self, args: Sequence[str], capture: bool = False, check: bool = True) -> subprocess.CompletedProcess:
        """Run ``studio ARGS`` (its stdout returned where ``capture``); a failure where ``check``
        is a RecipeError naming the step, the command and its last line of output."""
        args = [str(a) for a in args]
        shown = shlex.join(["studio", *args])
        self.log(f"{self._step}: {shown}")
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.log_path, "a", encoding="utf-8") as log_file:
            log_file.write(f"$ {shown}\n")
            log_file.flush()
            process = subprocess.Popen([*self.command, *args], stdin=subprocess.DEVNULL,
                                       stdout=subprocess.PIPE if capture else log_file, stderr=log_file, text=True)
            try:
                stdout, _ = process.communicate()
            except BaseException:
                _stop(process)
                raise
        done = subprocess.CompletedProcess(process.args, process.returncode, stdout or "", "")
        if check and done.returncode != 0:
            raise RecipeError(f"step {self._step}: `{shown}` exited {done.returncode}"
                              f"{_last_line(self.log_path)}; its output is in {self.log_path}")
        return done

    def resumed(self, run_dir: Path, epochs: int) -> bool:
        """Go on with the training cut off in ``run_dir``; where there is none, or it cannot resume
        (its episodes changed since), clear ``run_dir`` for a fresh one and return False."""
        if (run_dir / "last.pt").exists():
            self.log(f"{self._step}: resuming from {run_dir / 'last.pt'}")
            if self.studio(["train", "--resume", "--out", run_dir, "--epochs", epochs], check=False).returncode == 0:
                return True
            self.log(f"{self._step}: cannot resume; starting it over")
        shutil.rmtree(run_dir, ignore_errors=True)
        return False


class Step(ABC):
    """One named, run-once piece of a recipe."""

    name: str

    @abstractmethod
    def run(self, runner: StepRunner) -> None:
        """Do the step's work; raise RecipeError where it cannot."""


@dataclass(frozen=True)
class Commands(Step):
    """``studio`` commands run in order (each a verb and its options).

    ``data``: the library the commands record into. The episodes it holds when the step starts
    are noted (``OUT/.steps/NAME.before``); a step cut off and run again first moves what its
    cut-off attempt recorded to the library's trash, so the rerun records exactly the step's
    episodes (not a partial demonstration or rollout beside a full set of new ones).
    """

    name: str
    commands: tuple[tuple[str, ...], ...]
    data: Path | None = None

    def run(self, runner: StepRunner) -> None:
        before = runner.out_dir / STEPS_DIR / f"{self.name}.before"
        if self.data is not None:
            if before.exists():
                self._trash_since(runner, before)
            else:
                before.write_text(json.dumps(_episode_ids(runner, self.name, self.data)) + "\n", encoding="utf-8")
        for args in self.commands:
            runner.studio(args)
        before.unlink(missing_ok=True)

    def _trash_since(self, runner: StepRunner, before: Path) -> None:
        try:
            kept = set(json.loads(before.read_text(encoding="utf-8")))
        except (OSError, ValueError) as exc:
            raise RecipeError(f"step {self.name}: {before} is unreadable ({exc}); give a fresh --out") from exc
        partial = [i for i in _episode_ids(runner, self.name, self.data) if i not in kept]
        if partial:
            runner.log(f"{self.name}: cut off before; moving its {len(partial)} episode(s) to the trash "
                       "and recording the step again")
            runner.studio(["episodes", "delete", *partial, "--data", self.data])


def _episode_ids(runner: StepRunner, step: str, data: Path) -> list[str]:
    """The live episodes of ``data``, oldest first (``studio episodes list --json``); none before
    the folder exists (the first recording makes it)."""
    if not Path(data).exists():
        return []
    listed = runner.studio(["episodes", "list", "--data", data, "--json"], capture=True)
    try:
        return [str(e["id"]) for e in json.loads(listed.stdout)["episodes"]]
    except (ValueError, KeyError, TypeError) as exc:
        raise RecipeError(f"step {step}: `studio episodes list --json` printed no episode list "
                          f"({type(exc).__name__}: {exc})") from exc


@dataclass(frozen=True)
class Training(Step):
    """``studio train SOURCE --data DATA --out RUN_DIR --epochs N OPTIONS``, resumed where cut off.

    ``source`` is what it starts from (``--init CKPT`` or ``--model KIND``).
    """

    name: str
    run_dir: Path
    epochs: int
    data: Path
    source: tuple[str, ...]
    options: tuple[str, ...] = ()

    def run(self, runner: StepRunner) -> None:
        if runner.resumed(self.run_dir, self.epochs):
            return
        runner.studio(["train", *self.source, "--data", self.data, "--out", self.run_dir,
                       "--epochs", self.epochs, *self.options])


@dataclass(frozen=True)
class Average(Step):
    """``studio average CKPT.. --out OUT``: the checkpoints' weights averaged (a model soup); an
    average left by a cut-off run is replaced, as ``studio average`` refuses to overwrite."""

    name: str
    out: Path
    checkpoints: tuple[Path, ...]

    def run(self, runner: StepRunner) -> None:
        self.out.unlink(missing_ok=True)
        runner.studio(["average", *self.checkpoints, "--out", self.out])


@dataclass(frozen=True)
class LabelValidation(Step):
    """The library's episodes after the first ``training_episodes`` (the demonstrations trained
    on) labelled as the validation split."""

    name: str
    data: Path
    training_episodes: int = 9

    def run(self, runner: StepRunner) -> None:
        for episode_id in _episode_ids(runner, self.name, self.data)[self.training_episodes:]:
            runner.studio(["episodes", "label", episode_id, "--split", "validation", "--data", self.data])


@dataclass(frozen=True)
class Recipe:
    """Named steps run in order in ``out_dir``; ``checkpoint`` is the policy they make.

    ``settings`` are what must stay the same when the recipe runs again in the same folder.
    """

    name: str
    out_dir: Path
    steps: tuple[Step, ...]
    checkpoint: Path
    settings: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        names = [s.name for s in self.steps]
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise ValueError(f"recipe {self.name}: step names must be unique, {', '.join(twice)} repeat")

    @property
    def evaluate(self) -> str:
        return f"studio eval --checkpoint {self.checkpoint} --trials 30 --json"


def stderr_log(tag: str) -> Callable[[str], None]:
    """Timestamped lines on stderr, ``[TAG HH:MM:SS] message``."""
    return lambda message: print(f"[{tag} {datetime.now():%H:%M:%S}] {message}", file=sys.stderr, flush=True)


def run_recipe(recipe: Recipe, command: Sequence[str] | None = None, log: Callable[[str], None] | None = None,
               on_start: Callable[[Step, int], None] | None = None,
               on_step: Callable[[StepRecord], None] | None = None) -> RecipeSummary:
    """Run the steps not finished before, in order.

    Args:
        recipe: What to run, and where.
        command: The child command line a ``studio VERB`` runs as (default :func:`studio_command`).
        log: Where the step lines go (default: timestamped on stderr).
        on_start: Called with each step (and its 1-based index) before it runs.
        on_step: Called with each step's record when it finished (or was finished before).

    Raises:
        RecipeError: A step failed (its marker is not written: a rerun starts with it), or the
            folder was made by another recipe or with other settings.
    """
    log = log or stderr_log(recipe.name)
    steps_dir = recipe.out_dir / STEPS_DIR
    try:
        steps_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RecipeError(f"--out {recipe.out_dir}: cannot make the run folder ({exc.strerror or exc})") from exc
    _claim(recipe, steps_dir / IDENTITY_FILE)
    runner = StepRunner(recipe.out_dir, command or studio_command(), log)
    started = time.monotonic()
    ran = 0
    for index, step in enumerate(recipe.steps, start=1):
        marker = steps_dir / step.name
        step_started = time.monotonic()
        done_before = marker.exists()
        if done_before:
            log(f"{step.name}: done before, skipped")
        else:
            if on_start:
                on_start(step, index)
            runner.begin(step.name)
            step.run(runner)
            marker.touch()
            ran += 1
        if on_step:
            on_step(StepRecord(step=step.name, index=index, steps=len(recipe.steps), ran=not done_before,
                               seconds=round(time.monotonic() - step_started, 3)))
    return RecipeSummary(recipe=recipe.name, out=str(recipe.out_dir), steps=len(recipe.steps), ran=ran,
                         skipped=len(recipe.steps) - ran, seconds=round(time.monotonic() - started, 3),
                         checkpoint=str(recipe.checkpoint), evaluate=recipe.evaluate)


def _claim(recipe: Recipe, path: Path) -> None:
    """Write which recipe makes this folder, or refuse a folder another recipe (or other settings) made."""
    mine = RecipeIdentity(recipe=recipe.name, settings=recipe.settings)
    if path.exists():
        try:
            theirs = RecipeIdentity.model_validate_json(path.read_text(encoding="utf-8"))
        except (OSError, ValidationError) as exc:
            raise RecipeError(f"{path} is not a recipe's record ({type(exc).__name__}); "
                              "give a fresh --out") from exc
        if theirs != mine:
            made = " ".join(f"--{k} {v}" for k, v in theirs.settings.items())
            raise RecipeError(f"{recipe.out_dir} was made by `studio {theirs.recipe}{' ' + made if made else ''}`: "
                              "run that again to go on, or give a fresh --out")
        return
    path.write_text(mine.model_dump_json() + "\n", encoding="utf-8")


def _stop(process: subprocess.Popen) -> None:
    """Let an interrupted child finish (the terminal's Ctrl-C reached it too), then make sure it ends."""
    try:
        process.wait(timeout=INTERRUPT_GRACE_S)
        return
    except subprocess.TimeoutExpired:
        process.terminate()
    try:
        process.wait(timeout=INTERRUPT_GRACE_S)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()


def _last_line(log_path: Path) -> str:
    try:
        lines = [line.strip() for line in log_path.read_text(encoding="utf-8", errors="replace").splitlines()]
    except OSError:
        return ""
    last = next((line for line in reversed(lines) if line and not line.startswith("$ ")), "")
    return f" ({last[:200]})" if last else ""
