"""What every command shares: the one-line user errors, the argument parser and the types of its options.

A command raises `CommandError("one clear line")` for anything the user can act on (exit status 1) and
`UsageError("--flag ...: what is wrong")` for an option value found wrong after parsing (exit status 2, as
argparse's own usage errors). Both are `panovine.errors.UserError`s: the dispatcher prints them without a
traceback. Option types refuse bad values with one line that names the option (argparse adds it), e.g.
`panovine sim collect: error: argument --size: frames must be at least 8x8 pixels, got '4x4'`.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Callable, NoReturn

from panovine.errors import USAGE, UsageError, UserError
from panovine.outputs import OutputError, check_output


class CommandError(UserError):
    """A failure the user can act on: printed as one line, exit status 1, no traceback."""


class Parser(argparse.ArgumentParser):
    """argparse with usage errors in one line: `prog: error: message (see prog --help)`, exit status 2.
    (argparse prints the whole usage first, which wraps over several lines for one mistake.)
    Subcommand parsers are of the same class (argparse makes them with the parent's class)."""

    def error(self, message: str) -> NoReturn:
        self.exit(USAGE, f"{self.prog}: error: {message} (see `{self.prog} --help`)\n")

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        # The deepest parser's name (`panovine bus monitor`) ends up in the parsed arguments (a
        # subcommand's defaults are copied over its parent's): errors found later name the command.
        self.set_defaults(command_prog=self.prog)


def note(text: str | None) -> None:
    """A line the user should read beside the output (which weights, what was clamped): on stderr, so
    that --json output stays one object."""
    if text:
        print(f"note: {text}", file=sys.stderr, flush=True)


def output_arg(flag: str, path, **check) -> Path:
    """`panovine.outputs.check_output(path, **check)` for the option `flag`: its one usage line names the
    option (`--out x.avi: expected a .mp4 or .gif file name`). Call it before the work starts."""
    try:
        return check_output(path, **check)
    except OutputError as err:
        raise UsageError(f"{flag} {err}") from None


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
episode_arg = number_arg(whole=True, minimum=0)  # an episode index (its upper bound is the store's)


def seed_arg(text: str) -> int:
    """argparse type for a seed: numpy's SeedSequence, torch and the native simulation's 32-bit generator
    all take a whole number in 0..2^32-1."""
    seed = number_arg(whole=True, minimum=0)(text)
    if seed >= 2**32:
        raise argparse.ArgumentTypeError(f"must be below 2^32 (4294967296), got {text}")
    return seed


def check_device(name: str, flag: str = "--device") -> str:
    """Refuse, with one usage line, a torch device this machine does not have (before any work starts):
    a misspelt one, CUDA without a GPU (or a CUDA-less torch), a GPU index past the last."""
    import torch

    try:
        device = torch.device(name)
    except (RuntimeError, ValueError) as err:
        raise UsageError(f"{flag} {name}: not a torch device ({str(err).splitlines()[0]})") from None
    if device.type == "cuda":
        if not torch.cuda.is_available():
            why = "this torch is built without CUDA" if torch.version.cuda is None else "torch sees no CUDA GPU"
            raise UsageError(f"{flag} {name}: {why} on this machine; use --device cpu")
        count = torch.cuda.device_count()
        if device.index is not None and device.index >= count:
            raise UsageError(f"{flag} {name}: this machine has {count} CUDA GPU(s), cuda:0..cuda:{count - 1}")
    elif device.type == "mps" and not torch.backends.mps.is_available():
        raise UsageError(f"{flag} {name}: Apple MPS is not available on this machine; use --device cpu")
    elif device.type not in ("cpu", "cuda", "mps"):
        raise UsageError(f"{flag} {name}: panovine runs on cpu, cuda or mps, not {device.type}")
    return name


def pick_arg(text: str) -> tuple[str, str]:
    """argparse type of `--pick CHOICE=OPTION` (a scene option forced); `dict(args.pick)` collects them."""
    name, sep, option = text.partition("=")
    if not (sep and name and option):
        raise argparse.ArgumentTypeError(f"expects CHOICE=OPTION, got {text!r}")
    return name, option


def image_size_arg(text: str) -> tuple[int, int]:
    """argparse type for camera frame sizes written HEIGHTxWIDTH (96x96, 240x320)."""
    try:
        height, width = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected HEIGHTxWIDTH such as 96x96, got {text!r}") from None
    if height < 8 or width < 8:
        raise argparse.ArgumentTypeError(f"frames must be at least 8x8 pixels, got {text!r}")
    return height, width


def add_execute_steps_argument(parser) -> None:
    """`--execute-steps`, shared by `eval` and `deploy`: unset, the checkpoint's `model.execute_steps` decides."""
    parser.add_argument("--execute-steps", type=positive_int_arg, default=None,
                        help="policy ticks (0.2 s) each predicted chunk is followed before the next prediction "
                             "(default: the checkpoint's model.execute_steps, the whole chunk unless set)")
