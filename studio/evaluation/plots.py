"""The evaluation plots of SPEC §10 as PNG files, from the trials' per-step records.

* ``wrist_torque.png``: |τ6| of the left wrist over time, a line per trial (a colour per bed
  height), the 1 N·m line of the success checker and each trial's lift onset; reaching should stay
  under the line, lifting go over it.
* ``hand_height.png``: the left palm's height over time, a colour per bed height, the bed's
  height dotted in the same colour, the lift onsets marked.
* ``sknet_ab.png``: SKNet's branch weights a (solid) and b (dashed) over time, a panel per
  modality (angle, torque); written only when some trial recorded them (not for the scripted
  demonstrator or a baseline model).

matplotlib is imported here only, when a plot is drawn, with the Agg backend (no display).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from studio.evaluation.runner import TrialResult
from studio.evaluation.success import WRIST_TORQUE_THRESHOLD_NM
from studio.sim.world import CONTROL_PERIOD_S

WRIST_TORQUE_PNG = "wrist_torque.png"
HAND_HEIGHT_PNG = "hand_height.png"
SKNET_AB_PNG = "sknet_ab.png"
#: why ``sknet_ab.png`` is not written, as the command says it
SKNET_SKIPPED = f"{SKNET_AB_PNG} skipped: no trial recorded SKNet a / b (the scripted demonstrator or a baseline model)"
FIGURE_SIZE_IN = (8.0, 4.0)
DPI = 100
MODALITIES = ("angle", "torque")


def has_sknet_weights(results: Sequence[TrialResult]) -> bool:
    """Whether any trial recorded SKNet's a / b (then :func:`write_plots` draws ``sknet_ab.png``)."""
    return any(r.sk_a is not None and r.sk_b is not None for r in results)


def write_plots(results: Sequence[TrialResult], out_dir: Path) -> list[Path]:
    """Write the plots of ``results`` into ``out_dir`` (created if missing); the files written.

    ``sknet_ab.png`` is left out when no trial has a / b (:data:`SKNET_SKIPPED` says why)."""
    if not results:
        raise ValueError("no trials to plot")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = _height_colours(results)
    written = [_wrist_torque(plt, results, colours, out_dir / WRIST_TORQUE_PNG),
               _hand_height(plt, results, colours, out_dir / HAND_HEIGHT_PNG)]
    if has_sknet_weights(results):
        written.append(_sknet_ab(plt, results, colours, out_dir / SKNET_AB_PNG))
    return written


def _height_colours(results: Sequence[TrialResult]) -> dict[float, str]:
    heights = sorted({r.bed_height_cm for r in results})
    palette = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown",
               "tab:pink", "tab:gray", "tab:olive", "tab:cyan")
    return {h: palette[i % len(palette)] for i, h in enumerate(heights)}


def _title(results: Sequence[TrialResult], what: str) -> str:
    heights = len({r.bed_height_cm for r in results})
    return f"{what} — {results[0].policy}, {len(results)} trials at {heights} bed heights"


def _draw_series(ax, results, colours, series, linestyle: str = "solid", onsets: bool = True) -> None:
    """A line per trial of ``series(trial)`` (None: none) over time, one collection per bed height;
    each trial's lift onset as a marker on its line."""
    from matplotlib.collections import LineCollection

    for height, colour in colours.items():
        lines, onset_t, onset_v = [], [], []
        for r in results:
            if r.bed_height_cm != height:
                continue
            values = series(r)
            if values is None or not len(values):
                continue
            lines.append([(t * CONTROL_PERIOD_S, v) for t, v in enumerate(values)])
            onset = r.verdict.lift_onset_step
            if onset is not None and onset < len(values):
                onset_t.append(onset * CONTROL_PERIOD_S)
                onset_v.append(values[onset])
        if lines:
            ax.add_collection(LineCollection(lines, colors=colour, linewidths=0.8, linestyles=linestyle, alpha=0.7))
        if onsets and onset_t:
            ax.scatter(onset_t, onset_v, marker="v", s=18, color=colour, edgecolors="black", linewidths=0.5, zorder=3)
    ax.autoscale_view()


def _legend_by_height(ax, colours: dict[float, str], extra: list, loc: str) -> None:
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color=c, label=f"bed {h:g} cm") for h, c in colours.items()]
    ax.legend(handles=handles + extra, fontsize=7, loc=loc, ncol=2 if len(handles) > 4 else 1)


def _onset_marker():
    from matplotlib.lines import Line2D

    return Line2D([], [], color="black", marker="v", linestyle="none", markersize=5, label="lift onset")


def _save(plt, fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def _wrist_torque(plt, results, colours, path: Path) -> Path:
    from matplotlib.lines import Line2D

    fig, ax = plt.subplots(figsize=FIGURE_SIZE_IN)
    _draw_series(ax, results, colours, lambda r: [abs(v) for v in r.wrist_torque_nm])
    ax.axhline(WRIST_TORQUE_THRESHOLD_NM, color="black", linestyle="--", linewidth=1.0)
    threshold = Line2D([], [], color="black", linestyle="--",
                       label=f"{WRIST_TORQUE_THRESHOLD_NM:g} N·m (reaching under, lifting over)")
    ax.set_title(_title(results, "Left wrist (joint 6) torque"), fontsize=10)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("|τ6| (N·m)")
    ax.set_ylim(bottom=0.0)
    _legend_by_height(ax, colours, [threshold, _onset_marker()], "upper left")
    return _save(plt, fig, path)


def _hand_height(plt, results, colours, path: Path) -> Path:
    from matplotlib.lines import Line2D

    fig, ax = plt.subplots(figsize=FIGURE_SIZE_IN)
    _draw_series(ax, results, colours, lambda r: [100.0 * v for v in r.left_hand_height_m])
    for h, c in colours.items():
        ax.axhline(h, color=c, linestyle=":", linewidth=1.0)
    bed = Line2D([], [], color="gray", linestyle=":", label="bed height")
    ax.set_title(_title(results, "Left hand height"), fontsize=10)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("left palm height (cm)")
    _legend_by_height(ax, colours, [bed, _onset_marker()], "upper center")
    return _save(plt, fig, path)


def _sknet_ab(plt, results, colours, path: Path) -> Path:
    from matplotlib.lines import Line2D

    fig, axes = plt.subplots(1, len(MODALITIES), figsize=FIGURE_SIZE_IN, sharey=True)
    for ax, modality in zip(axes, MODALITIES):
        _draw_series(ax, results, colours, lambda r: (r.sk_a or {}).get(modality))
        _draw_series(ax, results, colours, lambda r: (r.sk_b or {}).get(modality), linestyle="dashed", onsets=False)
        ax.set_title(modality, fontsize=9)
        ax.set_xlabel("time (s)")
        ax.set_ylim(-0.02, 1.02)
    axes[0].set_ylabel("branch weight (0–1)")
    fig.suptitle(_title(results, "SKNet a / b"), fontsize=10)
    extra = [Line2D([], [], color="black", label="a"), Line2D([], [], color="black", linestyle="--", label="b = 1 − a"),
             _onset_marker()]
    _legend_by_height(axes[-1], colours, extra, "best")
    return _save(plt, fig, path)
