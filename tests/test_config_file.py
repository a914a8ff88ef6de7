"""The one YAML reader: errors with file, line and key; duplicate keys refused; every problem at once;
and the typed Calibration with its one joint-table schema, read and written the same everywhere."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from panovine.calibration import AUTHORS, Calibration, CalibrationError, authors_joint_table, joint_table_from_mapping, \
    joint_table_mapping
from panovine.config_file import ConfigError, ConfigErrors, parse_yaml, read_yaml
from panovine.host.config import EXAMPLE_CONFIG, RobotConfig, load_example
from panovine.robot_model import RobotModel

TEXT = """\
name: probe
body:
  length: 6.0
  width: 2
items:
  - {kind: box, size: 1}
  - {kind: cone, size: -1}
"""


def read(text: str = TEXT, **kwargs):
    return parse_yaml(text, "probe.yaml", **kwargs)


def test_errors_name_file_line_and_key():
    top = read().fields()
    body = top.sub("body")
    assert body.number("length", minimum=0.1) == 6.0
    with pytest.raises(ConfigError, match=r"^probe.yaml:4: body.width: must be at least 3, got 2$"):
        body.number("width", minimum=3)
    with pytest.raises(ConfigError, match=r"^probe.yaml:2: body.depth: missing$"):
        body.number("depth")  # a missing key: the line of the mapping that lacks it
    second = top.sub_items("items")[1]
    with pytest.raises(ConfigError, match=r"^probe.yaml:7: items\[1\].kind: unknown value 'cone' \(one of: box\)$"):
        second.text("kind", choices=("box",))
    with pytest.raises(ConfigError, match=r"^probe.yaml:7: items\[1\].colour: missing$"):
        second.vector("colour", 3)


def test_unknown_keys_are_refused_by_name_and_line():
    top = read().fields()
    top.text("name")
    top.sub("body").number("length")
    with pytest.raises(ConfigError, match=r"^probe.yaml:5: items: unknown key \(expected one of: body, name\)$"):
        top.finish()


def test_duplicate_keys_are_refused_with_both_lines():
    with pytest.raises(ConfigError, match=r"^probe.yaml:4: duplicate key 'length' \(first at line 3\)$"):
        read("name: x\nbody:\n  length: 6\n  length: 7\n")


def test_merge_keys_may_override_without_being_duplicates():
    text = "base: &base {a: 1, b: 2}\nitem: {<<: *base, b: 3}\n"
    data = read(text).data
    assert data["item"] == {"a": 1, "b": 3}


def test_a_collecting_document_reports_every_problem_in_file_order():
    text = "name: x\nname: y\nitems:\n  - {size: -1}\n  - {size: 2}\n  - {size: -3}\nextra: 1\n"
    document = read(text, collect=True)
    top = document.fields()
    top.text("name")

    def item(fields):
        return fields.number("size", minimum=0)

    sizes = document.each(top.sub_items("items"), item)
    assert sizes == [2.0]  # the good item is read; the bad ones are recorded
    top.finish()
    with pytest.raises(ConfigErrors) as err:
        document.close()
    lines = str(err.value).splitlines()
    assert lines == [
        "probe.yaml:2: duplicate key 'name' (first at line 1)",
        "probe.yaml:4: items[0].size: must be at least 0, got -1",
        "probe.yaml:6: items[2].size: must be at least 0, got -3",
        "probe.yaml:7: extra: unknown key (expected one of: items, name)",
    ]


def test_not_yaml_and_unreadable_files_are_one_line(tmp_path):
    with pytest.raises(ConfigError, match=r"^probe.yaml:\d+: not valid YAML \(expected"):
        read("a: [1,\nb: 2\n")
    with pytest.raises(ConfigError, match=r"missing.yaml: cannot read"):
        read_yaml(tmp_path / "missing.yaml")


def test_a_robot_config_file_reports_all_its_problems_with_lines(tmp_path):
    lines = EXAMPLE_CONFIG.read_text().splitlines()
    def edit(prefix: str, new: str) -> int:
        index = next(i for i, line in enumerate(lines) if line.strip().startswith(prefix))
        lines[index] = new
        return index + 1

    motor_line = edit("motor_id:", "  motor_id: 0")
    pulse_line = edit("pulse_ms:", "  pulse_ms: 0")
    name_line = edit("name: example-vine", "name: example-vine\nnmae: typo")
    path = tmp_path / "robot.yaml"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ConfigError, match=rf"robot.yaml:{pulse_line + 1}: joint_control.pulse_ms"):
        RobotConfig.load(path)  # without collect: the first problem in reading order
    with pytest.raises(ConfigErrors) as err:
        RobotConfig.load(path, collect=True)
    got = [(p.line, p.key) for p in err.value.problems]
    assert got == [(name_line + 1, "nmae"), (pulse_line + 1, "joint_control.pulse_ms"),
                   (motor_line + 1, "spool.motor_id")]


def test_the_authors_table_is_one_word_and_round_trips():
    table = joint_table_from_mapping(AUTHORS, "j0")
    assert table.x == authors_joint_table().x and joint_table_mapping(table) == AUTHORS
    own = joint_table_from_mapping({"ticks": [-1000, 1000], "degrees": [10, -10]}, "j1")
    assert joint_table_mapping(own) == {"ticks": [-1000.0, 1000.0], "degrees": [10.0, -10.0]}
    with pytest.raises(CalibrationError, match="exactly the keys 'ticks' and 'degrees'"):
        joint_table_from_mapping({"x": [0, 1], "y": [0, 1]}, "j2")


def test_calibration_reads_both_encoders_with_their_signs_and_inverts():
    table = joint_table_from_mapping({"ticks": [-1000, 1000], "degrees": [-20, 20]}, "j")
    calibration = Calibration((table,) * 6, ((1, -1), (-1, 1), (1, -1), (1, -1), (1, -1), (1, -1)))
    angles = np.deg2rad([10, -5, 0, 20, -20, 3])
    ticks = calibration.encoder_ticks(angles)
    assert ticks[:4].tolist() == [500, -500, 250, -250]  # joint 1's primary reads with sign -1
    np.testing.assert_allclose(calibration.joint_angles(ticks), angles, atol=np.deg2rad(0.05))
    per_encoder = calibration.encoder_angles(np.array([500, -300, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]))
    np.testing.assert_allclose(np.rad2deg(per_encoder[0]), [10, 6])  # each encoder alone
    assert calibration.joint_angles(np.array([500, -300] + [0] * 10))[0] == pytest.approx(np.deg2rad(8))


def test_every_writer_uses_the_one_schema():
    config, model = load_example(), RobotModel.load()
    stored = json.loads(json.dumps(config.calibration.to_mapping()))
    assert stored["joints"] == [AUTHORS] * 6 and stored["encoder_signs"] == [[1, -1]] * 6
    assert stored["base_length"] == config.spool.odometer_to_length.to_mapping()
    assert model.to_mapping()["calibration"] == {"joints": AUTHORS}
    assert all(j["encoder_to_degrees"] == AUTHORS for j in config.to_mapping()["joints"])
    # a robot config written back reads to the same calibration
    again = RobotConfig.from_mapping(yaml.safe_load(yaml.safe_dump(config.to_mapping())), base_dir=EXAMPLE_CONFIG.parent)
    assert again.calibration.to_mapping() == config.calibration.to_mapping()
