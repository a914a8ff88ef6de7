"""`panovine config`: check a PanoVine YAML file before a command trips over it.

    panovine config check robot.yaml            # every problem on stderr, one line each: FILE:LINE: key: message
    panovine config check robot.yaml --json     # {"file", "kind", "ok", "problems": [{line, key, message}]}
    panovine config check my_scene.yaml --kind scene

A robot config is read in the reader's collect mode, so every problem of the file is listed (duplicate
keys, duplicate joint names, values out of range, unknown keys, ...); the commands that load it
(teleop, deploy, bus monitor, bus jog) run the same reader and refuse the file with the same lines. The
other kinds (robot model, physics, scene, policy preset) list every YAML-level problem (syntax,
duplicate keys, encoding) and then the first problem their reader finds. Exit status 1 when there is
any problem.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Callable

from panovine.app.arguments import CommandError
from panovine.config_file import ConfigError, ConfigErrors, read_yaml


def _load_robot(path: Path) -> None:
    from panovine.host.config import RobotConfig

    RobotConfig.load(path, collect=True)


def _load_model(path: Path) -> None:
    from panovine.robot_model import RobotModel

    RobotModel.load(path)


def _load_physics(path: Path) -> None:
    from panovine.sim.physics import PhysicsConfig

    PhysicsConfig.load(path)


def _load_scene(path: Path) -> None:
    from panovine.sim.scenes import SceneSpec

    SceneSpec.load(path)


def _load_policy(path: Path) -> None:
    from panovine.policy.config import load_config

    load_config(path)


# kind -> (reader, top-level keys only that kind has, one-line help)
KINDS: dict[str, tuple[Callable[[Path], None], tuple[str, ...], str]] = {
    "robot": (_load_robot, ("spool", "pressure", "joint_control"), "a robot config (host/configs/example_robot.yaml)"),
    "model": (_load_model, ("body", "local_units"), "a robot model (panovine/robot_model.yaml)"),
    "physics": (_load_physics, ("node_spacing", "physics_hz", "droop"), "simulator physics (sim/physics.yaml)"),
    "scene": (_load_scene, ("time_limit", "elements", "success"), "a simulator scene (sim/scenes/*.yaml)"),
    "policy": (_load_policy, ("model", "train", "data"), "a policy preset (policy/presets/*.yaml)"),
}


def configure(parser: argparse.ArgumentParser) -> None:
    actions = parser.add_subparsers(metavar="ACTION")
    check = actions.add_parser(
        "check", help="list every problem of a config file, each with its line; exit 1 if there is one",
        description="Read a PanoVine YAML file as the commands do and list every problem, one line each "
                    "(FILE:LINE: key: message). Exit status 1 if there is any.")
    check.add_argument("file", type=Path, help="the YAML file (a robot config unless --kind says otherwise)")
    check.add_argument("--kind", choices=("auto", *KINDS), default="auto",
                       help="what the file is: " + "; ".join(f"{k}: {v[2]}" for k, v in KINDS.items())
                            + " (default auto: from its top-level keys)")
    check.add_argument("--json", action="store_true", help="print one JSON object instead of lines")
    check.set_defaults(func=run_check)


def _kind_of(data: object) -> str:
    keys = set(data) if isinstance(data, dict) else set()
    scores = {kind: len(keys & set(marks)) for kind, (_, marks, _) in KINDS.items()}
    best = max(scores, key=scores.get)
    return best if scores[best] else "robot"


def check_file(path: Path, kind: str = "auto") -> tuple[str, list[ConfigError]]:
    """(the kind read, every problem found): the YAML-level ones, then the reader's of that kind."""
    problems: list[ConfigError] = []
    try:
        document = read_yaml(path, collect=True)
    except ConfigError as err:  # unreadable, not UTF-8, not YAML: nothing more can be read
        return (kind if kind != "auto" else "unknown"), [err]
    problems += document.problems
    if kind == "auto":
        kind = _kind_of(document.data)
    try:
        KINDS[kind][0](path)
    except ConfigErrors as errors:
        problems += errors.problems
    except ConfigError as err:
        problems.append(err)
    unique = {str(p): p for p in problems}  # the reader reports a duplicate key again
    return kind, sorted(unique.values(), key=lambda p: (p.line is None, p.line or 0))


def run_check(args: argparse.Namespace) -> int:
    kind, problems = check_file(args.file, args.kind)
    if args.json:
        print(json.dumps({"file": str(args.file), "kind": kind, "ok": not problems,
                          "problems": [{"line": p.line, "key": p.key, "message": p.message, "text": str(p)}
                                       for p in problems]}))
    else:
        for problem in problems:  # diagnostics, as a compiler gives them: FILE:LINE: ..., on stderr
            print(problem, file=sys.stderr)
        if not problems:
            print(f"{args.file}: {kind} config, no problems")
    if problems:
        read_as = "" if kind == "unknown" else f" (read as a {kind} file)"
        raise CommandError(f"{args.file}: {len(problems)} problem{'s' if len(problems) > 1 else ''}{read_as}")
    return 0
