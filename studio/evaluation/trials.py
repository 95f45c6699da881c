"""Reading `studio eval --trials-out` files back: one trial per JSON line, keyed by scene.

A scene is a trial's bed height and seed: the same eval seed gives every policy the same scenes,
so files of several policies (or of a policy and the scripted demonstrator) compare scene by scene.
(``NAME=FILE,..`` on a command line: :func:`studio.commands.options.named_trial_files`.)
"""
from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

from pydantic import ValidationError

from studio.evaluation.runner import TrialResult
from studio.evaluation.exceptions import TrialsFileError

Scene = tuple[float, int]  # (bed height cm, trial seed)




def read_trials(paths: Iterable[Path]) -> dict[Scene, TrialResult]:
    """One policy's trials by scene, from one or more files (one per eval seed, say).

    Raises:
        TrialsFileError: a file that cannot be read, a line that is not a trial, or a scene read twice
            (the same file or eval seed given again).
    """
    trials: dict[Scene, TrialResult] = {}
    for path in paths:
        try:
            lines = Path(path).read_text().splitlines()
        except OSError as exc:
            raise TrialsFileError(f"{path}: {exc.strerror or exc}") from exc
        for number, line in enumerate(lines, 1):
            if not line.strip():
                continue
            try:
                trial = TrialResult.model_validate_json(line)
            except ValidationError as exc:
                raise TrialsFileError(f"{path}:{number}: not a studio eval --trials-out line "
                                      f"({exc.errors()[0]['msg']})") from exc
            scene = (trial.bed_height_cm, trial.seed)
            if scene in trials:
                raise TrialsFileError(f"{path}:{number}: {trial.bed_height_cm:g} cm trial seed {trial.seed} read "
                                      "twice for this policy (the same file or eval seed given again?)")
            trials[scene] = trial
    return trials
