"""`panovine config check` and the reader under it: every problem with its line, YAML 1.2 numbers, files
that are not UTF-8; every shipped YAML file passes."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from panovine.app.cli import main
from panovine.config_file import ConfigError, parse_yaml, read_yaml
from panovine.host.config import EXAMPLE_CONFIG, RobotConfig
from panovine.policy.config import load_config

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("text, value", [("1e-1", 0.1), ("2E5", 2e5), ("-3e+2", -300.0), ("1.0e-3", 1e-3), ("12", 12),
                                         ("1_000", 1000), ("e5", "e5"), ("1e", "1e"), ("'1e-1'", "1e-1")])
def test_numbers_are_read_as_yaml_1_2_reads_them(text, value):
    read = parse_yaml(f"x: {text}", "t").data["x"]
    assert read == value and type(read) is type(value)


def test_a_set_override_reads_numbers_the_same_way():
    assert load_config("sim-small", ["train.lr=1e-4"]).train.lr == pytest.approx(1e-4)


def test_a_file_that_is_not_utf8_is_one_line_with_its_line(tmp_path):
    path = tmp_path / "robot.yaml"
    path.write_bytes("name: x\n\nlabel: caf\u00e9\n".encode("latin-1"))
    with pytest.raises(ConfigError) as err:
        read_yaml(path)
    assert str(err.value) == f"{path}:3: not UTF-8 text (byte 0xE9 at offset 19): save it as UTF-8"


def robot_file(tmp_path: Path, edit) -> Path:
    path = tmp_path / "robot.yaml"
    path.write_text(edit(EXAMPLE_CONFIG.read_text()))
    return path


def test_every_problem_of_a_robot_config_with_its_line(tmp_path, capsys):
    path = robot_file(tmp_path, lambda t: t.replace("name: pair2_distal, ", "name: pair1_distal,")
                      .replace("name: pair3_distal, ", "name: pair1_distal,")
                      .replace("  motor_id: 1\n", "  motor_id: 1\n  motor_id: 2\n")
                      .replace("max_speed_m_s: 0.10", "max_speed_m_s: 1e-1"))  # a number, not a problem
    assert main(["config", "check", str(path), "--json"]) == 1
    report = json.loads(capsys.readouterr().out)
    assert report["kind"] == "robot" and report["ok"] is False
    lines = path.read_text().splitlines()
    problems = [(p["line"], p["key"], p["message"]) for p in report["problems"]]
    assert problems == [
        (31, "joints[3].name", "'pair1_distal' is already the name of joints[1]"),
        (33, "joints[5].name", "'pair1_distal' is already the name of joints[1]"),
        (46, None, "duplicate key 'motor_id' (first at line 45)"),
    ]
    assert "pair2_proximal" not in lines[30] and "name: pair1_distal" in lines[30] and "motor_id: 2" in lines[45]
    assert main(["config", "check", str(path)]) == 1
    err = capsys.readouterr().err.splitlines()
    assert err == [f"{path}:31: joints[3].name: 'pair1_distal' is already the name of joints[1]",
                   f"{path}:33: joints[5].name: 'pair1_distal' is already the name of joints[1]",
                   f"{path}:46: duplicate key 'motor_id' (first at line 45)",
                   f"panovine config check: error: {path}: 3 problems (read as a robot file)"]
    with pytest.raises(ConfigError) as loading:  # what a command loading the file meets (app/robots.py)
        RobotConfig.load(path, collect=True)
    assert str(loading.value).splitlines() == err[:3]


@pytest.mark.parametrize("path, kind", [
    ("host/configs/example_robot.yaml", "robot"), ("panovine/robot_model.yaml", "model"), ("sim/physics.yaml", "physics"),
    ("sim/scenes/course.yaml", "scene"), ("sim/scenes/reach.yaml", "scene"), ("policy/presets/paper.yaml", "policy"),
    ("policy/presets/sim-small.yaml", "policy"),
])
def test_every_shipped_file_passes_as_its_kind(capsys, path, kind):
    assert main(["config", "check", str(ROOT / path), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report == {"file": str(ROOT / path), "kind": kind, "ok": True, "problems": []}


def test_a_scene_checked_as_a_scene_reports_its_reader_problem(tmp_path, capsys):
    path = tmp_path / "scene.yaml"
    path.write_text((ROOT / "sim/scenes/reach.yaml").read_text().replace("time_limit: 60", "time_limit: -1"))
    assert main(["config", "check", str(path), "--kind", "scene"]) == 1
    err = capsys.readouterr().err.splitlines()
    assert err[0] == "scene.yaml:7: time_limit: must be at least 1, got -1"  # the scene reader names files by name
