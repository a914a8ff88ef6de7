"""The `panovine` command: one entry point, one subcommand per job, each a module of this ring.

Every subcommand module exposes `configure(parser)`, which adds its arguments and sets `func` (returns an
exit code). The modules import what their work needs (torch, the simulator, the serial port) inside the
functions that do it, so `panovine protocol ...` never pays for torch.

`main` is the one top-level handler. Exit statuses: 0 done; 1 the job could not be done (bad or damaged
data, a resource that is missing or stops answering: `panovine.errors.UserError`, printed as one line);
2 usage (a bad option, from argparse or a `UsageError`); 130 Ctrl-C; 141 the output pipe closed; 70 a
bug in panovine (anything else): its traceback, and how to report it.
"""

from __future__ import annotations

import argparse
import os
import sys
import traceback
from types import ModuleType

from panovine import __version__
from panovine.app import (
    bus_cli,
    config_cli,
    data_cli,
    deploy_cli,
    eval_cli,
    firmware_cli,
    protocol_cli,
    sim_cli,
    teleop_cli,
    train_cli,
)
from panovine.app.arguments import Parser
from panovine.errors import UserError

BUG = 70  # exit status of an unexpected exception (sysexits' EX_SOFTWARE)

# name -> (module, one-line help). Keep in the order a user meets them.
COMMANDS: dict[str, tuple[ModuleType, str]] = {
    "protocol": (protocol_cli, "packet spec: generate code, check freshness, write docs, demo"),
    "firmware-sim": (firmware_cli, "run the native firmware (lead + locals) on a simulated bus behind a pty"),
    "bus": (bus_cli, "diagnose the robot bus: scan, monitor, jog, stats, capture, decode"),
    "config": (config_cli, "check a robot config (or another PanoVine YAML file): every problem, with its line"),
    "sim": (sim_cli, "simulated robot: view cameras, collect expert demonstrations"),
    "teleop": (teleop_cli, "drive a robot (real, full-stack or simulated) with the joystick and record demonstrations"),
    "data": (data_cli, "demonstration stores: info, check, video, merge, view (Rerun), export/import (LeRobot)"),
    "train": (train_cli, "train the diffusion-transformer policy"),
    "eval": (eval_cli, "evaluate a policy checkpoint in closed loop in the simulator"),
    "deploy": (deploy_cli, "run a policy checkpoint on a robot (real, full-stack or simulated) at 5 Hz"),
}


def _top_parser() -> argparse.ArgumentParser:
    lines = "\n".join(f"  {name:<14}{help_}" for name, (_, help_) in COMMANDS.items())
    return Parser(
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
        print(__version__)
        return 0
    if ns.command is None:
        top.print_help()
        return 2
    module, help_ = COMMANDS[ns.command]
    parser = Parser(prog=f"panovine {ns.command}", description=help_)
    module.configure(parser)
    args = parser.parse_args(argv[1:])
    if not hasattr(args, "func"):
        parser.print_help()
        return 2
    prog = args.command_prog  # the action's own name: `panovine bus monitor`
    try:
        return int(args.func(args) or 0)
    except UserError as err:  # one line per problem (a config file may have several)
        for line in str(err).splitlines() or [type(err).__name__]:
            print(f"{prog}: error: {line}", file=sys.stderr)
        return err.exit_code
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        # The reader went away (`panovine bus decode x.pvcap | head`): stop quietly, as Unix tools do.
        # Point stdout at /dev/null so the interpreter's final flush does not raise again.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141  # 128 + SIGPIPE, what a shell reports for a tool killed by the broken pipe
    except Exception:  # a bug: every failure a user can act on is a UserError
        traceback.print_exc()
        print(f"{prog}: internal error: this is a bug in panovine {__version__}, not a problem with your "
              "input. Please report it (an issue in the PanoVine repository) with the command line, "
              "the traceback above and `panovine --version`.", file=sys.stderr)
        return BUG
