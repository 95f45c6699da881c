"""Does SKNet's proprioceptive attention move with the task (issue 41)?

    python -m research.sknet_attention CHECKPOINT [--heights 62,65] [--trials 1] [--seed 0]
        [--out DIR] [--compare-frozen] [drive options]

The paper (Miyake et al., §VI) reads SKNet's branch weights as attention that moves: for the
joint angles a ≈ 0 (the 5×1 branch), for the torques a ≈ 1, both fluctuating when the lift
begins. This drives closed-loop trials of a checkpoint the way `studio eval` does (the
evaluation's own scenes for ``--seed``, its `drive` and `judge`, one thread) and records at
every control step SKNet's a per branch channel (``PolicyStep.sk_a_channels``; the channel
layout is sknet.py's: ``sk_channels_per_modality`` angle channels, then as many torque
channels) and the pre-softmax logit difference of the two branches per channel,
l₃ − l₅ (a = sigmoid(l₃ − l₅)), read by a forward hook on SKNet's selection layer. The phases
are the success checker's: reach (steps before the insertion), insert (from the insertion step
to the lift onset), lift (from the lift onset).

Written to ``--out``: ``attention.json`` (per trial and pooled: per modality and channel the
mean / min / max / std of a per phase, the share of channel-steps with a < 0.1 or > 0.9,
the change at the lift onset — the mean over the 10 steps from it minus the 10 before it — and
the logit difference's mean / min / max; under ``a_over_unit_box``, how far a could move: its
range over random inputs in the normalised box, :func:`reachable_range`) and one PNG per trial (a per modality and per channel
over time, the logit difference below, the insertion and the lift onset marked).

``--compare-frozen`` is the frozen probe: after the trials above it runs the same scenes again
with a (and b = 1 − a) of every channel frozen, at every step, to its mean over all steps of
those trials (:func:`freeze_attention`; ``--freeze-a`` gives the values instead), and adds
both success tables to the JSON. Research only: the policy's own code has no such switch.
"""

from __future__ import annotations

import argparse
import json
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from policy.model.sknet import MODALITIES, SelectiveKernel  # noqa: E402
from studio.commands.options import add_drive_arguments, drive_settings_from  # noqa: E402
from studio.evaluation.runner import PolicySpec, drive, make_source  # noqa: E402
from studio.evaluation.scenes import SceneDraw  # noqa: E402
from studio.evaluation.success import judge  # noqa: E402
from studio.sim import World, WorldConfig  # noqa: E402
from studio.sim.world import MannequinPlacement  # noqa: E402

EPISODE_STEPS = 260
ONSET_WINDOW = 10  # steps before / after the lift onset compared
SATURATED_LOW, SATURATED_HIGH = 0.1, 0.9
PHASES = ("reach", "insert", "lift")


# ------------------------------------------------------------------ hooks on SKNet
class LogitProbe:
    """Records, at every pass of ``sknet``, l₃ − l₅ per channel ``[N, channels]`` (the branch
    logits' difference before the softmax: a = sigmoid(l₃ − l₅)) into :attr:`last`."""

    def __init__(self, sknet: SelectiveKernel) -> None:
        self.last: torch.Tensor | None = None
        self._handle = sknet.select.register_forward_hook(self._hook)

    def _hook(self, _module, _inputs, output: torch.Tensor) -> None:
        logits = output.detach().reshape(output.shape[0], 2, -1)
        self.last = logits[:, 0] - logits[:, 1]

    def remove(self) -> None:
        self._handle.remove()


def freeze_attention(sknet: SelectiveKernel, a: torch.Tensor | Sequence[float]):
    """Make ``sknet`` use ``a`` (``[channels]``, in (0, 1); b = 1 − a) at every pass, whatever its input.

    A forward hook on the selection layer replaces its logits by (log a, log(1 − a)), whose
    softmax across the branches is a, b; the branches themselves (U₃, U₅) still see the input.
    Returns the hook's handle (``.remove()`` unfreezes)."""
    a = torch.as_tensor(a, dtype=torch.float32).reshape(-1)
    channels = 2 * sknet.channels_per_modality
    if a.numel() != channels:
        raise ValueError(f"freeze_attention: {a.numel()} weights for {channels} channels")
    if not bool(((a > 0) & (a < 1)).all()):
        raise ValueError("freeze_attention: every a must lie strictly between 0 and 1")
    frozen = torch.cat([torch.log(a), torch.log1p(-a)])

    def hook(_module, _inputs, output: torch.Tensor) -> torch.Tensor:
        return frozen.to(output.dtype).expand(output.shape[0], -1)

    return sknet.select.register_forward_hook(hook)


# ------------------------------------------------------------------ trials
@dataclass
class AttentionTrace:
    """One trial: its scene, verdict and per-step a and logit difference ``[T, channels]``."""

    bed_height_cm: float
    trial: int
    seed: int
    reaching_success: bool
    lifting_success: bool
    insertion_step: int | None
    lift_onset_step: int | None
    a: np.ndarray
    logit: np.ndarray
    frozen: bool = False
    reasons: list[str] = field(default_factory=list)


def run_trial(spec: PolicySpec, world: World, bed_height_cm: float, trial: int, seed: int,
              frozen_a: np.ndarray | None = None, steps: int = EPISODE_STEPS) -> AttentionTrace:
    """The ``trial``-th evaluation scene at ``bed_height_cm`` for eval seed ``seed`` (as
    ``studio eval --seed`` draws it), driven and judged as the evaluation does."""
    s = SceneDraw(seed=seed).scene_seed(bed_height_cm, trial)
    obs = world.reset(bed_height_cm=bed_height_cm, placement=MannequinPlacement.sample(s))
    source = make_source(spec, world, s)
    sknet = source.runner.model.sknet
    if sknet is None:
        raise SystemExit("this checkpoint has no SKNet (a baseline policy)")
    if frozen_a is not None:
        freeze_attention(sknet, frozen_a)
    probe = LogitProbe(sknet)
    a_steps, logit_steps = [], []

    def record(_t, _read) -> None:
        ch = source.last_step.sk_a_channels
        a_steps.append(np.concatenate([ch[m] for m in MODALITIES]))
        logit_steps.append(probe.last[0].numpy().astype(np.float64))

    traj = drive(world, source, obs, steps, on_step=record)
    probe.remove()
    v = judge(traj)
    return AttentionTrace(bed_height_cm, trial, s, v.reaching_success, v.lifting_success, v.insertion_step,
                          v.lift_onset_step, np.array(a_steps), np.array(logit_steps), frozen_a is not None,
                          list(v.reasons))


# ------------------------------------------------------------------ numbers
def phase_slices(steps: int, insertion: int | None, onset: int | None) -> dict[str, slice]:
    """reach: before the insertion; insert: the insertion to the lift onset; lift: from the onset
    (a phase the trial never reached is left out)."""
    out = {"reach": slice(0, insertion if insertion is not None else steps)}
    if insertion is not None:
        out["insert"] = slice(insertion, onset if onset is not None else steps)
    if onset is not None:
        out["lift"] = slice(onset, steps)
    return {k: v for k, v in out.items() if v.stop > v.start}


def _stats(x: np.ndarray) -> dict[str, float]:
    return {"mean": round(float(x.mean()), 4), "min": round(float(x.min()), 4), "max": round(float(x.max()), 4),
            "std": round(float(x.std()), 4)}


def channel_names(channels_per_modality: int) -> list[str]:
    return [f"{m}{i}" for m in MODALITIES for i in range(channels_per_modality)]


def summarise(a: np.ndarray, logit: np.ndarray, insertion: int | None, onset: int | None,
              window: int = ONSET_WINDOW) -> dict:
    """The numbers of one trial (or of trials laid end to end, with no phases: insertion = onset = None).

    ``a``, ``logit`` ``[T, channels]``, angle channels first."""
    m = a.shape[1] // 2
    names = channel_names(m)
    series = {"angle": a[:, :m].mean(1), "torque": a[:, m:].mean(1)}
    series.update({n: a[:, i] for i, n in enumerate(names)})
    out: dict = {"phases": {}, "saturation": {}, "logit_difference": {}}
    for phase, sl in phase_slices(len(a), insertion, onset).items():
        out["phases"][phase] = {"steps": [sl.start, sl.stop], **{k: _stats(v[sl]) for k, v in series.items()}}
    for i, modality in enumerate(MODALITIES):
        block = a[:, i * m:(i + 1) * m]
        out["saturation"][modality] = {"below_0.1": round(float((block < SATURATED_LOW).mean()), 4),
                                       "above_0.9": round(float((block > SATURATED_HIGH).mean()), 4)}
    out["logit_difference"] = {n: _stats(logit[:, i]) for i, n in enumerate(names)}
    out["logit_difference"]["abs_max"] = round(float(np.abs(logit).max()), 4)
    if onset is not None and onset >= window and onset + window <= len(a):
        out["lift_onset_change"] = {k: round(float(v[onset:onset + window].mean() - v[onset - window:onset].mean()), 4)
                                    for k, v in series.items()}
        out["lift_onset_window"] = window
    return out


def pooled_summary(traces: Sequence[AttentionTrace]) -> dict:
    """:func:`summarise`'s numbers over all ``traces`` together: each phase's steps of every trial
    pooled (and ``all``: every step), the saturation and logit difference over every step, the
    lift-onset change averaged over the trials that have one."""
    m = traces[0].a.shape[1] // 2
    names = channel_names(m)
    every_a = np.concatenate([t.a for t in traces])
    out = summarise(every_a, np.concatenate([t.logit for t in traces]), None, None)
    whole = {k: v for k, v in out["phases"]["reach"].items() if k != "steps"}  # no phases given: every step
    out["phases"] = {"all": {"steps": len(every_a), **whole}}
    for phase in PHASES:
        parts = [t.a[sl] for t in traces
                 for name, sl in phase_slices(len(t.a), t.insertion_step, t.lift_onset_step).items() if name == phase]
        if parts:
            a = np.concatenate(parts)
            series = {"angle": a[:, :m].mean(1), "torque": a[:, m:].mean(1), **{n: a[:, i] for i, n in enumerate(names)}}
            out["phases"][phase] = {"steps": len(a), **{k: _stats(v) for k, v in series.items()}}
    changes = [summarise(t.a, t.logit, t.insertion_step, t.lift_onset_step).get("lift_onset_change") for t in traces]
    changes = [c for c in changes if c is not None]
    if changes:
        out["lift_onset_change"] = {k: round(float(np.mean([c[k] for c in changes])), 4) for k in changes[0]}
        out["lift_onset_change_max_abs"] = {k: round(float(np.max([abs(c[k]) for c in changes])), 4)
                                            for k in changes[0]}
        out["lift_onset_trials"] = len(changes)
    return out


def reachable_range(sknet: SelectiveKernel, samples: int = 2000, seed: int = 0) -> dict[str, dict[str, float]]:
    """How far a *could* move: a per channel over ``samples`` inputs J drawn uniformly from
    [0, 1]^28, the normalised box every training sample lies in (min, max, 1st and 99th percentile).
    A range much wider than the trials' says the trials' inputs do not move the pooled features
    SKNet selects on; one as narrow says the selection hardly reads its input at all."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        a = sknet(torch.rand(samples, 2 * sknet.joints, generator=g)).a.numpy()
    names = channel_names(sknet.channels_per_modality)
    return {n: {"min": round(float(a[:, i].min()), 4), "p1": round(float(np.percentile(a[:, i], 1)), 4),
                "p99": round(float(np.percentile(a[:, i], 99)), 4), "max": round(float(a[:, i].max()), 4)}
            for i, n in enumerate(names)}


def per_channel_mean(traces: Sequence[AttentionTrace]) -> np.ndarray:
    """a per channel over every step of ``traces`` (what :func:`freeze_attention` freezes to)."""
    return np.concatenate([t.a for t in traces]).mean(0)


def success_table(traces: Sequence[AttentionTrace]) -> list[dict]:
    rows = []
    for h in sorted({t.bed_height_cm for t in traces}):
        at = [t for t in traces if t.bed_height_cm == h]
        rows.append({"bed_height_cm": h, "trials": len(at), "reaching_success": sum(t.reaching_success for t in at),
                     "lifting_success": sum(t.lifting_success for t in at)})
    return rows


# ------------------------------------------------------------------ plots
def plot_trace(trace: AttentionTrace, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    m = trace.a.shape[1] // 2
    t = np.arange(len(trace.a)) * 0.05
    fig, axes = plt.subplots(3, 1, figsize=(7.5, 6.5), sharex=True)
    colours = {"angle": "tab:blue", "torque": "tab:red"}
    for i, modality in enumerate(MODALITIES):
        axes[0].plot(t, trace.a[:, i * m:(i + 1) * m].mean(1), color=colours[modality], label=f"{modality} (mean)")
        for c in range(m):
            style = ("-", "--", ":", "-.")[c % 4]
            axes[1].plot(t, trace.a[:, i * m + c], style, color=colours[modality], label=f"{modality} ch{c}")
            axes[2].plot(t, trace.logit[:, i * m + c], style, color=colours[modality], label=f"{modality} ch{c}")
    axes[0].set_ylabel("a per modality")
    axes[1].set_ylabel("a per channel")
    axes[2].set_ylabel("l3 - l5 (logit)")
    for ax in axes[:2]:
        ax.set_ylim(0, 1)
        ax.axhline(0.5, color="grey", lw=0.5)
    for ax in axes:
        for step, label, col in ((trace.insertion_step, "insertion", "green"), (trace.lift_onset_step, "lift onset", "black")):
            if step is not None:
                ax.axvline(step * 0.05, color=col, lw=1, ls="--", label=label if ax is axes[0] else None)
        ax.legend(fontsize=7, loc="upper right", ncol=2)
    axes[2].set_xlabel("time (s)")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=72)
    plt.close(fig)


# ------------------------------------------------------------------ command line
def _trace_json(trace: AttentionTrace) -> dict:
    return {"bed_height_cm": trace.bed_height_cm, "trial": trace.trial, "seed": trace.seed, "frozen": trace.frozen,
            "reaching_success": trace.reaching_success, "lifting_success": trace.lifting_success,
            "insertion_step": trace.insertion_step, "lift_onset_step": trace.lift_onset_step,
            "reasons": trace.reasons}


def main(argv: Sequence[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint")
    ap.add_argument("--heights", default="62,65", help="bed heights, cm (default 62,65)")
    ap.add_argument("--trials", type=int, default=1, help="per height (default 1)")
    ap.add_argument("--seed", type=int, default=0, help="eval seed: the scenes `studio eval --seed` draws (default 0)")
    ap.add_argument("--out", default="sknet_attention", help="folder for attention.json and the PNGs")
    ap.add_argument("--compare-frozen", action="store_true",
                    help="run the same scenes again with a frozen to its per-channel mean over the trials")
    ap.add_argument("--freeze-a", default=None, metavar="A,A,..",
                    help="with --compare-frozen: freeze to these a per channel (angle channels, then torque "
                         "channels) instead of the trials' means, e.g. 0.5,0.5,0.5,0.5 for an even mix")
    ap.add_argument("--no-plots", action="store_true")
    add_drive_arguments(ap)
    args = ap.parse_args(argv)
    from policy.exceptions import PolicyError

    if not os.path.isfile(args.checkpoint):
        raise SystemExit(f"checkpoint not found: {args.checkpoint}")
    try:
        settings = drive_settings_from(args, [args.checkpoint])
        heights = [float(h) for h in args.heights.split(",")]
        given_a = None if args.freeze_a is None else np.array([float(x) for x in args.freeze_a.split(",")])
    except (ValueError, PolicyError) as e:
        raise SystemExit(str(e)) from None
    if given_a is not None and not args.compare_frozen:
        raise SystemExit("--freeze-a is what --compare-frozen freezes to: give both")
    torch.set_num_threads(1)
    spec = PolicySpec(kind="checkpoint", checkpoint=args.checkpoint, **settings.drive_options())
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    world = World(WorldConfig())
    traces = [run_trial(spec, world, h, k, args.seed) for h in heights for k in range(args.trials)]
    m = traces[0].a.shape[1] // 2
    report: dict = {"checkpoint": args.checkpoint, "seed": args.seed, "drive": settings.model_dump(),
                    "channels": channel_names(m), "trials": []}
    for tr in traces:
        report["trials"].append({**_trace_json(tr), **summarise(tr.a, tr.logit, tr.insertion_step, tr.lift_onset_step)})
        if not args.no_plots:
            name = f"{Path(args.checkpoint).stem}_{tr.bed_height_cm:g}cm_trial{tr.trial}.png"
            verdict = "lifted" if tr.lifting_success else ("reached" if tr.reaching_success else "failed")
            plot_trace(tr, out_dir / name, f"{Path(args.checkpoint).name}, {tr.bed_height_cm:g} cm, trial {tr.trial} "
                                           f"(scene {tr.seed}): {verdict}")
    pooled_a = np.concatenate([t.a for t in traces])
    report["pooled"] = pooled_summary(traces)
    from policy.checkpoint import load_checkpoint

    report["a_over_unit_box"] = reachable_range(load_checkpoint(args.checkpoint).build_model().sknet)
    report["table"] = {"unfrozen": success_table(traces)}
    if args.compare_frozen:
        if given_a is not None:
            if given_a.size != 2 * m:
                raise SystemExit(f"--freeze-a: {given_a.size} values for {2 * m} channels")
            mean_a, source = given_a, "given (--freeze-a)"
        else:
            mean_a = per_channel_mean(traces)
            source = f"mean over all {len(pooled_a)} steps of the {len(traces)} unfrozen trials above"
        report["frozen_a"] = dict(zip(channel_names(m), np.round(mean_a, 4).tolist()))
        report["frozen_a_from"] = source
        frozen = [run_trial(spec, world, h, k, args.seed, frozen_a=mean_a) for h in heights for k in range(args.trials)]
        report["table"]["frozen"] = success_table(frozen)
        report["frozen_trials"] = [_trace_json(t) for t in frozen]
    world.close()
    (out_dir / "attention.json").write_text(json.dumps(report, indent=1))
    print(json.dumps({"table": report["table"], "pooled_saturation": report["pooled"]["saturation"]}))


if __name__ == "__main__":
    main()
