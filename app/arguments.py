"""What every command shares: the one-line user error and the argparse types of its options.

A command raises `CommandError("one clear line")` for anything the user can act on; the dispatcher prints
it without a traceback and exits with status 1. Option types refuse bad values with a usage line that
names the option (argparse adds it), e.g. `argument --size: frames must be at least 8x8 pixels, got '4x4'`.
"""

from __future__ import annotations

import argparse
import math
from typing import Callable


class CommandError(Exception):
    """A failure the user can act on: printed as one line, exit status 1, no traceback."""


def number_arg(*, whole: bool = False, minimum: float | None = None, maximum: float | None = None,
               above: float | None = None) -> Callable[[str], float]:
    """argparse type for a finite number (an int with `whole`) within the given bounds."""

    def parse(text: str):
        try:
            value = int(text) if whole else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a {'whole number' if whole else 'number'}: {text!r}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"not a finite number: {text!r}")
        if above is not None and value <= above:
            raise argparse.ArgumentTypeError("must be positive, got " + text if above == 0 else f"must be above {above:g}, got {text}")
        if minimum is not None and maximum is not None and not minimum <= value <= maximum:
            raise argparse.ArgumentTypeError(f"must be in [{minimum:g}, {maximum:g}], got {text}")
        if minimum is not None and value < minimum:
            raise argparse.ArgumentTypeError(f"must be at least {minimum:g}, got {value:g}")
        if maximum is not None and value > maximum:
            raise argparse.ArgumentTypeError(f"must be at most {maximum:g}, got {value:g}")
        return value

    return parse


number = number_arg()
whole_number = number_arg(whole=True)
positive_number = number_arg(above=0)
positive_int_arg = number_arg(whole=True, minimum=1)


def image_size_arg(text: str) -> tuple[int, int]:
    """argparse type for camera frame sizes written HEIGHTxWIDTH (96x96, 240x320)."""
    try:
        height, width = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected HEIGHTxWIDTH such as 96x96, got {text!r}") from None
    if height < 8 or width < 8:
        raise argparse.ArgumentTypeError(f"frames must be at least 8x8 pixels, got {text!r}")
    return height, width
