"""The one progress bar of the project: a live tqdm bar on a terminal, whole log lines anywhere else.

    with progress_bar(total=len(jobs), desc="collect course", unit="episode") as bar:
        for job in jobs:
            ...
            bar.set_postfix(success="3/4")
            bar.update()

On a terminal this is plain tqdm. When the stream is not a terminal (a log file, CI, `make demo | tee`)
tqdm would write one carriage-return-separated refresh ten times a second, which a log shows as one
endless line or thousands of them. There the bar writes whole lines instead, with the same numbers
(count, total, percent, rate, elapsed, postfix): the first, then one whenever `LINE_EVERY_S` seconds
have passed or the count has moved on by `LINE_EVERY_PERCENT` of the total, and the last one at close.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable, Iterable
from typing import IO

from tqdm import tqdm

LINE_EVERY_S = 10.0
LINE_EVERY_PERCENT = 5.0


class _Discard:
    """Where tqdm's closing carriage return goes when lines are written instead of a live bar."""

    @staticmethod
    def write(text: str) -> None:
        pass

    @staticmethod
    def flush() -> None:
        pass


class LineProgress(tqdm):
    """tqdm that writes a whole line when one is due (see the module docstring) instead of redrawing."""

    def __init__(self, *args, every_s: float = LINE_EVERY_S, every_percent: float = LINE_EVERY_PERCENT,
                 clock: Callable[[], float] = time.monotonic, **kwargs):
        self._every_s, self._every_percent, self._clock = every_s, every_percent, clock
        self._line_time = -math.inf
        self._line_n: float | None = None
        # The numbers without the bar's drawing.
        prefix = "{desc}: " if kwargs.get("desc") else ""
        numbers = "{percentage:3.0f}% {n_fmt}/{total_fmt} [{elapsed}<{remaining}" if kwargs.get("total") else "{n_fmt} [{elapsed}"
        kwargs.setdefault("bar_format", prefix + numbers + ", {rate_fmt}{postfix}]")
        kwargs["bar_format"] = kwargs["bar_format"].replace("{bar}|", "").replace("{bar}", "")
        super().__init__(*args, **kwargs)

    def _percent(self) -> float | None:
        return 100.0 * self.n / self.total if self.total else None

    def _due(self) -> bool:
        if self._line_n is None:
            return True
        if self.n == self._line_n:
            return False
        if self._clock() - self._line_time >= self._every_s:
            return True
        percent, previous = self._percent(), (100.0 * self._line_n / self.total if self.total else None)
        return percent is not None and math.floor(percent / self._every_percent) > math.floor(previous / self._every_percent)

    def _write_line(self) -> None:
        text = self.__str__().strip()
        self.fp.write(text + "\n")
        self.fp.flush()
        self._line_time, self._line_n = self._clock(), self.n

    def update(self, n: float = 1) -> bool | None:
        displayed = super().update(n)  # tqdm refreshes (calls display) at most every `mininterval`
        if not self.disable and self._due():
            self._write_line()
        return displayed

    def display(self, msg: str | None = None, pos: int | None = None) -> bool:
        if msg is None and self._due():  # msg '' is tqdm clearing a terminal line: nothing to do here
            self._write_line()
        return True

    def close(self) -> None:
        if self.disable:
            return
        if self._line_n != self.n:
            self._write_line()  # the final numbers, once
        self.leave = False
        stream, self.fp = self.fp, _Discard()
        try:
            super().close()
        finally:
            self.fp = stream


def progress_bar(iterable: Iterable | None = None, *, total: float | None = None, desc: str | None = None,
                 unit: str = "it", enabled: bool = True, file: IO[str] | None = None, **kwargs) -> tqdm:
    """A tqdm bar on `file` (default stderr): live on a terminal, log lines elsewhere; `enabled=False`
    shows nothing. Other keyword arguments go to tqdm (initial, leave, bar_format, ...)."""
    stream = sys.stderr if file is None else file
    is_terminal = getattr(stream, "isatty", lambda: False)()
    kind = tqdm if is_terminal else LineProgress
    if is_terminal:
        kwargs.setdefault("dynamic_ncols", True)
    return kind(iterable, total=total, desc=desc, unit=unit, file=stream, disable=not enabled, **kwargs)


def progress_print(text: str) -> None:
    """Print a line (stdout) without breaking a live bar: it appears above the bar."""
    tqdm.write(text)
