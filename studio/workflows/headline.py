"""The recipes that made the shipped policy: ``studio improve`` and ``studio headline``.

**improve** (what made ``policy/pretrained/sknet_dagger.pt`` from ``sknet_13xs.pt``): rounds of
the same DAgger step. Each round drives its start policy over fresh scenes at the training
heights with the right arm's torque lead, has the scripted demonstrator relabel them, then
trains the start policy 6 epochs on them, held near its weights (``--set anchor_weight=0.05``).
Round 1 starts from ``start`` (``OUT/ft1``; from 13xs it is ``sknet_ft1.pt``), round n from round
n - 1 on its own rollouts of the same scenes (``OUT/ftN``; round 2 from 13xs is the shipped
``sknet_dagger.pt``). Per round, in ``OUT/dataN``: 12 demonstrations (9 to train on, 3 for
validation), 180 scenes anywhere in the placement range and 90 + 90 with the mannequin
>= 1.5 cm toward the bed's head end / foot end; about 45 minutes a round on 2 cores.

**headline** (the whole chain from nine demonstrations, about 155 minutes on 2 cores, then the
improve rounds): the start policy from nine scripted demonstrations, then closed-loop
relabelling (``studio dagger``) with weight averaging (``studio average``), through the average
of the palm-weighted iterations 9 and 10, iteration 11 from that average, iteration 12 on twice
the scenes, to iteration 13xs on scenes with the mannequin far along the body (``OUT/it13xs``,
shipped as ``sknet_13xs.pt``), then two improve rounds from it (``OUT/ft1``, ``OUT/ft2``). Only
the steps that led to the best policy run (``--model baseline``: the same steps from a start
policy without SKNet, the paper's ablation under this recipe): the record's iteration 5 (even split), 8 (training),
9 unweighted and 10 with the milder weights were side branches; iteration 8's rollouts are
recorded, since the later iterations train on them. The shipped 13xs came from the
demonstrator's earlier descent, over the neck; with today's (``studio/teleop/scripted.py``) a
run is a new, unmeasured draw.

Seeds, epochs, learning rates and loss weights are the recipes' own, not options: they are what
was measured. A recording step (demonstrations, a rollout collection) cut off and rerun first
moves what the cut-off attempt recorded to the library's trash, then records the step again.
"""

from __future__ import annotations

from pathlib import Path

from studio.workflows.recipe import Average, Commands, LabelValidation, Recipe, Step, Training

TRAINING_HEIGHTS = "59,65,71"
LR = "0.0005"
# the left joints that move the palm most, weighted in the joint loss (PALM2S: on both arms, as
# 13xs and its fine-tunes were trained)
PALM = "3,1.5,2,3,1,1.5,1,1,1,1,1,1,1,1"
PALM2 = "6,1.5,3,5,1,1.5,1,1,1,1,1,1,1,1"
PALM2S = "6,1.5,3,5,1,1.5,1,6,1.5,3,5,1,1.5,1"
# improve's rollouts are driven with the right arm's torque lead, the policy alone (no demonstrator mix)
LEAD = ("--torque-feedforward", "right", "--beta", "0")
IMPROVE_EPOCHS = 6
DEFAULT_ROUNDS = 2
DEFAULT_THREADS = 2
#: the start policy's proprioceptive encoder: the shipped policy's, or the paper's ablation without SKNet
MODELS = ("sknet", "baseline")
DEFAULT_MODEL = "sknet"


def palm_weights(weights: str) -> tuple[str, str]:
    """``studio train``'s setting of the joint loss's per-channel angle weights."""
    return "--set", f"loss_weights.angle_channels=[{weights}]"


def demonstration_steps(data: Path, suffix: str = "") -> list[Step]:
    """Nine scripted demonstrations (3 per training height), three more for validation, labelled so."""
    return [Commands(f"demos{suffix}", (("demo", "--episodes", "9", "--data", str(data)),), data),
            Commands(f"validation_demos{suffix}", (("demo", "--episodes", "3", "--seed", "100", "--data", str(data)),),
                     data),
            LabelValidation(f"validation_labels{suffix}", data)]


def improve_round(out_dir: Path, n: int, start: Path, threads: int) -> list[Step]:
    """Round ``n``: ``start``'s relabelled rollouts in ``OUT/dataN``, then ``OUT/ftN`` fine-tuned from it."""
    data = out_dir / f"data{n}"

    def dagger(rollouts: int, seed: int, *along: str) -> tuple[str, ...]:
        return ("dagger", "--checkpoint", str(start), "--data", str(data), "--bed-heights", TRAINING_HEIGHTS,
                "--rollouts", str(rollouts), "--seed", str(seed), *along, *LEAD)

    return [*demonstration_steps(data, str(n)),
            Commands(f"anywhere{n}", (dagger(60, 30),), data),
            Commands(f"head_end{n}", (dagger(30, 31, "--min-along-cm", "1.5", "--along-side", "head"),), data),
            Commands(f"foot_end{n}", (dagger(30, 32, "--min-along-cm", "1.5", "--along-side", "feet"),), data),
            # the checkpoints name the lead their rollouts were driven with
            Training(f"ft{n}", out_dir / f"ft{n}", IMPROVE_EPOCHS, data, ("--init", str(start)),
                     ("--set", f"learning_rate={LR}", "--threads", str(threads), *palm_weights(PALM2S),
                      "--set", "anchor_weight=0.05", "--set", "drive.torque_feedforward=right"))]


def improve_steps(out_dir: Path, start: Path, rounds: int, threads: int) -> list[Step]:
    """``rounds`` improve rounds from ``start``, each from the one before."""
    if rounds < 1:
        raise ValueError(f"--rounds must be at least 1, got {rounds}")
    steps: list[Step] = []
    for n in range(1, rounds + 1):
        steps += improve_round(out_dir, n, start if n == 1 else out_dir / f"ft{n - 1}" / "last.pt", threads)
    return steps


def improve_recipe(out_dir: Path, start: Path, rounds: int = DEFAULT_ROUNDS,
                   threads: int = DEFAULT_THREADS) -> Recipe:
    """``studio improve``: rounds of demonstrator relabelling + anchored fine-tune from ``start``."""
    return Recipe("improve", out_dir, tuple(improve_steps(out_dir, start, rounds, threads)),
                  checkpoint=out_dir / f"ft{rounds}" / "last.pt", settings={"start": str(start)})


def dagger_chain_steps(out_dir: Path, threads: int, model: str = DEFAULT_MODEL) -> list[Step]:
    """From nine demonstrations to iteration 13xs (``OUT/it13xs``), everything in ``OUT/data``; the
    start policy's encoder is ``model`` (every later training fine-tunes it, so keeps it)."""
    if model not in MODELS:
        raise ValueError(f"--model must be one of {', '.join(MODELS)}, got {model!r}")
    data = out_dir / "data"

    def train(name: str, init: Path, epochs: int, *options: str) -> Training:
        """Fine-tune ``init`` on everything recorded so far."""
        return Training(name, out_dir / name, epochs, data, ("--init", str(init)),
                        ("--set", f"learning_rate={LR}", "--threads", str(threads), *options))

    def collect(name: str, seed: int, checkpoint: Path, beta: str, *groups: tuple[str, int],
                options: tuple[str, ...] = ()) -> Commands:
        """Relabelled rollouts of ``checkpoint``, ``rollouts`` scenes at each group of ``heights``."""
        return Commands(name, tuple(("dagger", "--checkpoint", str(checkpoint), "--data", str(data),
                                     "--bed-heights", heights, "--rollouts", str(rollouts), "--beta", beta,
                                     "--seed", str(seed), *options)
                                    for heights, rollouts in groups), data)

    def soup(name: str, a: Path, b: Path) -> Average:
        return Average(name, out_dir / f"{name}.pt", (a, b))

    def it(name: str) -> Path:
        return out_dir / name / "last.pt"

    steps: list[Step] = demonstration_steps(data)
    # the start policy from the demonstrations alone
    steps.append(Training("it0", out_dir / "it0", 100, data, ("--model", model),
                          ("--set", "model.temperature=0.05", "--set", "model.joint_horizon=10", "--threads", str(threads))))
    prev = out_dir / "it0" / "best.pt"
    # iterations 1-4 at the three training heights: number, betas, scenes per height, epochs
    for n, betas, scenes, epochs in ((1, ("0.5", "0"), 4, 30), (2, ("0.5", "0"), 4, 20), (3, ("0",), 8, 15),
                                     (4, ("0",), 8, 12)):
        for beta in betas:
            steps.append(collect(f"collect{n}_beta{beta}", 6 + n, prev, beta, (TRAINING_HEIGHTS, scenes)))
        steps.append(train(f"it{n}", prev, epochs))
        prev = it(f"it{n}")

    top, rest = ("71", 16), ("59,65", 4)  # iterations 5b-7: the top bed weighted
    steps += [collect("collect5b", 12, it("it4"), "0", top, rest),
              train("it5b", it("it4"), 10),
              soup("soup4_5b", it("it4"), it("it5b")),
              collect("collect6", 13, out_dir / "soup4_5b.pt", "0", top, rest),
              train("it6", out_dir / "soup4_5b.pt", 15),
              collect("collect7", 14, it("it6"), "0", top, rest),
              train("it7", it("it6"), 15),
              soup("soup6_7", it("it6"), it("it7"))]

    split = (("71", 12), ("59", 8), ("65", 4))  # iterations 8-11: 12, 8, 4 scenes
    steps += [collect("collect8", 15, it("it7"), "0", *split),
              collect("collect9", 16, out_dir / "soup6_7.pt", "0", *split),
              train("it9w", out_dir / "soup6_7.pt", 12, *palm_weights(PALM)),
              collect("collect10", 17, it("it9w"), "0", *split),
              train("it10s", it("it9w"), 12, *palm_weights(PALM2)),
              soup("soup9_10", it("it9w"), it("it10s")),
              collect("collect11", 18, out_dir / "soup9_10.pt", "0", *split),
              train("it11s", out_dir / "soup9_10.pt", 12, *palm_weights(PALM2))]
    # iteration 12: twice the scenes, driven by iteration 11
    steps += [collect("collect12", 19, it("it11s"), "0", ("71", 24), ("59", 16), ("65", 8)),
              train("it12", it("it11s"), 12, *palm_weights(PALM2))]
    # iteration 13xs: scenes with the mannequin >= 1.5 cm along the body, the palm weights on both arms
    steps += [collect("collect13x", 22, it("it12"), "0", ("71", 26), ("59", 17), ("65", 8),
                      options=("--min-along-cm", "1.5")),
              train("it13xs", it("it12"), 12, *palm_weights(PALM2S))]
    return steps


def headline_recipe(out_dir: Path, threads: int = DEFAULT_THREADS, rounds: int = DEFAULT_ROUNDS,
                    model: str = DEFAULT_MODEL) -> Recipe:
    """``studio headline``: the DAgger chain to 13xs, then ``rounds`` improve rounds from it; with
    ``model="baseline"`` the same recipe without SKNet (the paper's ablation)."""
    steps = dagger_chain_steps(out_dir, threads, model) + improve_steps(out_dir, out_dir / "it13xs" / "last.pt",
                                                                        rounds, threads)
    # a folder started with one encoder is not resumed with the other (sknet, the default, as before)
    settings = {} if model == DEFAULT_MODEL else {"model": model}
    return Recipe("headline", out_dir, tuple(steps), checkpoint=out_dir / f"ft{rounds}" / "last.pt", settings=settings)
