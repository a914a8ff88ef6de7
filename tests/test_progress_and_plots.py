"""The one progress bar (live on a terminal, whole lines elsewhere), the figures (PNG files) and the
training curves that `panovine train` draws beside its checkpoint."""

from __future__ import annotations

import io
import re

import cv2
import numpy as np
import pytest
from tqdm import tqdm

from panovine.plots import SuccessCount, plot_success_rates, plot_training_curves, wilson_interval
from panovine.progress import LineProgress, progress_bar


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_off_a_terminal_progress_is_a_line_every_few_percent_with_the_same_numbers():
    log = io.StringIO()
    with progress_bar(total=400, desc="collect", unit="episode", file=log) as bar:
        assert isinstance(bar, LineProgress)
        for done in range(400):
            bar.set_postfix_str(f"success={done + 1}", refresh=False)  # the numbers first, then the count
            bar.update()
    lines = log.getvalue().splitlines()
    assert "\r" not in log.getvalue()
    counts = [int(re.search(r"(\d+)/400", line).group(1)) for line in lines]
    assert counts == [0] + [20 * k for k in range(1, 21)]  # the start, every 5 %, the end once
    assert lines[-1].startswith("collect: 100% 400/400") and lines[-1].endswith("success=400]")


def test_without_a_total_lines_come_every_few_seconds():
    log, now = io.StringIO(), [0.0]
    bar = progress_bar(desc="teleop", unit="step", file=log, clock=lambda: now[0])
    for _ in range(95):
        now[0] += 0.5
        bar.update()
    bar.close()
    counts = [int(re.search(r"teleop: (\d+)", line).group(1)) for line in log.getvalue().splitlines()]
    assert counts == [0, 20, 40, 60, 80, 95]  # every 10 s of updates, then the final count


def test_on_a_terminal_it_is_the_live_bar_and_disabled_shows_nothing():
    screen = Terminal()
    with progress_bar(total=10, desc="x", file=screen) as bar:
        assert type(bar) is tqdm
        bar.update(10)
    assert "\r" in screen.getvalue()
    quiet = io.StringIO()
    with progress_bar(total=10, file=quiet, enabled=False) as bar:
        bar.update(10)
    assert quiet.getvalue() == ""


def test_wilson_intervals():
    assert wilson_interval(16, 20) == pytest.approx((0.5840, 0.9193), abs=1e-4)
    low, high = wilson_interval(0, 10)
    assert low == 0.0 and high == pytest.approx(0.2775, abs=1e-4)  # not zero-width at 0/n
    assert wilson_interval(10, 10)[1] == pytest.approx(1.0) and wilson_interval(10, 10)[0] == pytest.approx(0.7225, abs=1e-4)
    for trials in (5, 20, 100):
        for successes in range(trials + 1):
            low, high = wilson_interval(successes, trials)
            assert 0 <= low <= successes / trials <= high <= 1
    assert np.diff([np.subtract(*wilson_interval(n // 2, n)[::-1]) for n in (10, 40, 160)]).max() < 0  # narrows with n
    with pytest.raises(ValueError):
        wilson_interval(3, 2)


def test_charts_are_written_as_png(tmp_path):
    results = [SuccessCount("policy", "course", 16, 20), SuccessCount("replay", "course", 0, 20),
               SuccessCount("policy", "reach", 17, 20), SuccessCount("single camera", "reach", 0, 20)]
    chart = cv2.imread(str(plot_success_rates(results, tmp_path / "success.png")))
    assert chart is not None and chart.shape[0] > 300 and chart.shape[1] > 500
    assert (chart < 128).any(axis=2).mean() > 0.01  # bars and text, not a blank page
    records = [{"event": "epoch", "epoch": e, "train_loss": 1 / e, "val_loss": 1.2 / e if e % 2 == 0 else None} for e in range(1, 9)]
    curves = cv2.imread(str(plot_training_curves(records, tmp_path / "curves.png")))
    assert curves is not None and curves.shape[1] > 500
    with pytest.raises(ValueError):
        plot_success_rates([], tmp_path / "none.png")
    assert not (tmp_path / "none.png").exists()


def test_a_wide_legend_below_one_task_is_not_cut_off(tmp_path):
    results = [SuccessCount(f"method number {i} with a long label", "reach", i, 20) for i in range(10)]
    chart = cv2.imread(str(plot_success_rates(results, tmp_path / "one_task.png")), cv2.IMREAD_GRAYSCALE)
    edges = np.concatenate([chart[:, :3], chart[:, -3:]], axis=1)
    assert (edges > 250).all()  # nothing drawn reaches the image's left or right edge
