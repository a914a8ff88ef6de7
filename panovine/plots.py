"""Figures as PNG files (matplotlib, drawn off-screen): training curves and success rates with their
uncertainty.

    plot_training_curves(records, "runs/course/curves.png")      # per-epoch train/validation loss
    plot_success_rates([SuccessCount("policy", "course", 16, 20), ...], "results/success.png")
    wilson_interval(16, 20)                                        # (0.584, 0.919): 95% for 16/20
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

Z_95 = 1.959963984540054  # two-sided 95% normal quantile


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")  # files only: never a window, works without a display
    import matplotlib.pyplot as plt

    return plt


def wilson_interval(successes: int, trials: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval of a success rate (95% by default). Unlike the normal approximation it stays
    inside [0, 1] and is not zero-width at 0/n or n/n, which is where small evaluations often land."""
    if trials <= 0:
        raise ValueError(f"trials must be positive, got {trials}")
    if not 0 <= successes <= trials:
        raise ValueError(f"successes must be in 0..{trials}, got {successes}")
    p = successes / trials
    denominator = 1 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denominator
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denominator
    # At 0/n and n/n one bound is exactly 0 or 1; say so rather than leave rounding to decide.
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == trials else min(1.0, centre + half)
    return low, high


@dataclass(frozen=True)
class SuccessCount:
    method: str
    task: str
    successes: int
    rollouts: int


def plot_success_rates(results: Iterable[SuccessCount], out: str | Path, title: str = "Success rate (95% Wilson intervals)") -> Path:
    """Grouped bars: one group per task, one bar per method evaluated on it (methods in the order first
    seen, one colour each), each with its 95% Wilson interval and its successes/rollouts above it."""
    results = list(results)
    if not results:
        raise ValueError("no results to plot")
    plt = _pyplot()
    tasks = list(dict.fromkeys(r.task for r in results))
    methods = list(dict.fromkeys(r.method for r in results))
    cell = {(r.method, r.task): r for r in results}
    most = max(sum((m, t) in cell for m in methods) for t in tasks)
    width = 0.8 / most
    figure, axes = plt.subplots(figsize=(max(5.0, 1.5 + len(tasks) * most * 0.8), 4.2), dpi=110)
    colours = plt.get_cmap("tab10")
    shown = set()
    for t, task in enumerate(tasks):
        present = [m for m in methods if (m, task) in cell]
        for slot, method in enumerate(present):
            r = cell[(method, task)]
            lo, hi = wilson_interval(r.successes, r.rollouts)
            rate = r.successes / r.rollouts
            x = t + (slot - (len(present) - 1) / 2) * width
            index = methods.index(method)
            axes.bar([x], [rate], width * 0.92, yerr=[[rate - lo], [hi - rate]], capsize=4, color=colours(index % 10),
                     label=None if method in shown else method, error_kw={"elinewidth": 1.2, "ecolor": "#333333"})
            shown.add(method)
            if r.successes == 0:  # a bar of height 0: its colour on the axis still says whose it is
                axes.plot([x - width * 0.46, x + width * 0.46], [0.004, 0.004], color=colours(index % 10), linewidth=4,
                          solid_capstyle="butt")
            axes.text(x, hi + 0.02, f"{r.successes}/{r.rollouts}", ha="center", va="bottom", fontsize=8)
    axes.set_xticks(range(len(tasks)), tasks)
    axes.set_ylim(0, 1.12)
    axes.set_ylabel("success rate")
    axes.set_yticks(np.linspace(0, 1, 6))
    axes.grid(axis="y", alpha=0.3)
    axes.set_axisbelow(True)
    axes.set_title(title, fontsize=10)
    axes.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.09), ncols=min(len(methods), 5), frameon=False)
    return _save(figure, out)


def plot_training_curves(records: Sequence[dict], out: str | Path, title: str | None = None) -> Path:
    """Training and validation loss per epoch (log scale) from the run log's "epoch" records
    (`epoch`, `train_loss`, `val_loss` which may be None)."""
    epochs = [r for r in records if r.get("event", "epoch") == "epoch"]
    if not epochs:
        raise ValueError("no epoch records to plot")
    plt = _pyplot()
    figure, axes = plt.subplots(figsize=(6.0, 3.6), dpi=110)
    x = [r["epoch"] for r in epochs]
    axes.plot(x, [r["train_loss"] for r in epochs], marker="o", markersize=3, label="training")
    validated = [(r["epoch"], r["val_loss"]) for r in epochs if r.get("val_loss") is not None]
    if validated:
        axes.plot(*zip(*validated), marker="s", markersize=3, label="validation")
    losses = [r["train_loss"] for r in epochs] + [v for _, v in validated]
    if all(v > 0 for v in losses):
        axes.set_yscale("log")
    axes.set_xlabel("epoch")
    axes.set_ylabel("loss (noise prediction MSE)")
    axes.grid(alpha=0.3, which="both")
    axes.legend(fontsize=8, frameon=False)
    axes.set_title(title or f"training: {len(epochs)} epochs", fontsize=10)
    return _save(figure, out)


def _save(figure, out: str | Path) -> Path:
    from panovine.outputs import staged

    out = Path(out)
    figure.tight_layout()
    try:
        with staged(out) as partial:  # a reader (a browser, an auto-refreshing viewer) never sees half a PNG
            figure.savefig(partial, format="png", bbox_inches="tight")  # the legend sits below the axes
    finally:
        _pyplot().close(figure)
    return out
