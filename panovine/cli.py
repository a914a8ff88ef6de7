"""The `panovine` command: one entry point, one subcommand per layer.

Subcommand modules are imported only when chosen, so `panovine protocol ...` never pays for torch.
Each module exposes `configure(parser)`, which adds its arguments and sets `func` (returns an exit code).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

# name -> (module, one-line help). Keep in the order a user meets them.
COMMANDS: dict[str, tuple[str, str]] = {
    "protocol": ("panovine.protocol.cli", "packet spec: generate code, check freshness, write docs, demo"),
    "firmware-sim": ("panovine.firmware.cli", "run the native firmware (lead + locals) on a simulated bus behind a pty"),
    "bus": ("panovine.host.bus_cli", "diagnose the robot bus: scan, monitor, jog, stats, capture, decode"),
    "sim": ("panovine.sim.cli", "simulated robot: view cameras, collect expert demonstrations"),
    "teleop": ("panovine.host.teleop_cli", "drive a robot (real, full-stack or simulated) with the joystick and record demonstrations"),
    "data": ("panovine.data_cli", "inspect demonstration stores: info, video, merge"),
    "train": ("panovine.policy.train_cli", "train the diffusion-transformer policy"),
    "eval": ("panovine.policy.eval_cli", "evaluate a policy checkpoint in closed loop in the simulator"),
    "deploy": ("panovine.policy.deploy_cli", "run a policy checkpoint on a robot (real, full-stack or simulated) at 5 Hz"),
}


class CommandError(Exception):
    """A failure the user can act on: printed as one line, exit status 1, no traceback."""


def image_size_arg(text: str) -> tuple[int, int]:
    """argparse type for camera frame sizes written HEIGHTxWIDTH (96x96, 240x320)."""
    try:
        height, width = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected HEIGHTxWIDTH such as 96x96, got {text!r}") from None
    if height < 8 or width < 8:
        raise argparse.ArgumentTypeError(f"frames must be at least 8x8 pixels, got {text!r}")
    return height, width


def positive_int_arg(text: str) -> int:
    """argparse type for counts that must be at least 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def _top_parser() -> argparse.ArgumentParser:
    lines = "\n".join(f"  {name:<14}{help_}" for name, (_, help_) in COMMANDS.items())
    return argparse.ArgumentParser(
        prog="panovine",
        description="PanoVine vine-robot stack.",
        epilog=f"commands:\n{lines}\n\nRun `panovine COMMAND --help` for a command's options.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    top = _top_parser()
    top.add_argument("--version", action="store_true", help="print the package version and exit")
    top.add_argument("command", nargs="?", choices=list(COMMANDS), metavar="COMMAND")
    top.add_argument("args", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
    ns = top.parse_args(argv[:1] if argv and not argv[0].startswith("-") else argv)
    if ns.version:
        from panovine import __version__

        print(__version__)
        return 0
    if ns.command is None:
        top.print_help()
        return 2
    module_name, help_ = COMMANDS[ns.command]
    parser = argparse.ArgumentParser(prog=f"panovine {ns.command}", description=help_)
    importlib.import_module(module_name).configure(parser)
    args = parser.parse_args(argv[1:])
    if not hasattr(args, "func"):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except CommandError as err:
        print(f"panovine {ns.command}: error: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        # The reader went away (`panovine bus decode x.pvcap | head`): stop quietly, as Unix tools do.
        # Point stdout at /dev/null so the interpreter's final flush does not raise again.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141  # 128 + SIGPIPE, what a shell reports for a tool killed by the broken pipe
