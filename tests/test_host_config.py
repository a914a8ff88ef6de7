"""Robot config: the example loads as the authors' robot, and each kind of bad config names its key."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import yaml

from panovine.calibration import authors_joint_table
from panovine.host.ak80 import MitLimits
from panovine.config_file import ConfigError
from panovine.host.config import EXAMPLE_CONFIG, RobotConfig, load_example


def example_data() -> dict:
    # Through JSON so the joints no longer share the anchored dicts: a mutation touches one joint only.
    return json.loads(json.dumps(yaml.safe_load(EXAMPLE_CONFIG.read_text())))


def test_example_is_the_authors_robot():
    config = load_example()
    assert config.name == "example-vine"
    assert len(config.joints) == 6 and len(config.cameras) == 19
    authors = authors_joint_table()
    for joint in config.joints:
        np.testing.assert_allclose(joint.encoder_to_angle.x, authors.x)
        np.testing.assert_allclose(joint.encoder_to_angle.y, authors.y, atol=1e-12)
        assert joint.primary.node == joint.antagonist.node
        assert joint.primary.sign == -joint.antagonist.sign  # the second encoder reads the negative
    assert config.spool.limits == MitLimits(12.5, 50.0, 18.0, 500.0, 5.0)
    assert config.spool.can.bitrate == 1_000_000
    assert config.spool.watchdog_timeout == pytest.approx(0.25)
    assert [c.index for c in config.cameras] == list(range(19))
    assert all(c.path.startswith("/dev/v4l/by-path/") for c in config.cameras)
    assert config.robot_model is None and config.robot_model_path.name == "robot_model.yaml"
    assert config.source == EXAMPLE_CONFIG


def test_growth_speed_maps_through_radius_gear_and_eversion():
    spool = load_example().spool  # r = 0.05 m, gear 1, payout 2 m per m of growth
    assert spool.motor_velocity_for_growth(0.1) == pytest.approx(0.1 * 2 / 0.05)
    assert spool.motor_velocity_for_growth(-0.05) == pytest.approx(-2.0)


def test_to_mapping_reads_back_to_the_same_config():
    config = load_example()
    again = RobotConfig.from_mapping(config.to_mapping(), base_dir=EXAMPLE_CONFIG.parent)
    for a, b in zip(config.joints, again.joints):
        assert (a.name, a.primary, a.antagonist) == (b.name, b.primary, b.antagonist)
        np.testing.assert_allclose(a.encoder_to_angle.y, b.encoder_to_angle.y, atol=1e-12)
        assert math.isclose(a.max_angle, b.max_angle) and math.isclose(a.max_rate, b.max_rate)
    assert (again.spool, again.pressure, again.cameras, again.growth) == (config.spool, config.pressure, config.cameras, config.growth)


def _set(path: str, value):
    """Mutation that sets data[path] (dotted, with [i] list indices); value DELETE removes the key."""

    def mutate(data):
        *parents, last = path.replace("[", ".").replace("]", "").split(".")
        node = data
        for key in parents:
            node = node[int(key)] if isinstance(node, list) else node[key]
        if value is DELETE:
            del node[last]
        elif isinstance(node, list):
            node[int(last)] = value
        else:
            node[last] = value
        return data

    return mutate


DELETE = object()


def _joints(count):
    return lambda data: {**data, "joints": data["joints"][:count]}


def _duplicate_channel(data):
    data["joints"][3]["antagonist"] = dict(data["joints"][1]["primary"])
    return data


def _duplicate_camera_name(data):
    data["cameras"][5]["name"] = data["cameras"][4]["name"]
    return data


def _swap_table_x(data):
    x = data["joints"][3]["encoder_to_degrees"]["ticks"]
    x[2], x[3] = x[3], x[2]
    return data


BAD_CONFIGS = [
    ("missing key", _set("spool.motor_id", DELETE), "spool.motor_id: missing"),
    ("misspelt key", _set("joints[2].max_dutty", 0.5), "joints[2].max_dutty: unknown key (expected one of:"),
    ("unknown top-level key", _set("camras", []), "camras: unknown key"),
    ("text for a number", _set("spool.radius_m", "5cm"), "spool.radius_m: expected a finite number, got str '5cm'"),
    ("boolean for a number", _set("growth.max_speed_m_s", True), "growth.max_speed_m_s: expected a finite number"),
    ("node out of range", _set("joints[1].primary.node", 7), "joints[1].primary.node: must be in 1..6, got 7"),
    ("bad motor channel", _set("joints[1].primary.channel", 2), "joints[1].primary.channel: must be one of 0, 1, got 2"),
    ("sign zero", _set("joints[0].antagonist.sign", 0), "joints[0].antagonist.sign: must be one of 1, -1, got 0"),
    ("motor used twice", _duplicate_channel, "joints[3].antagonist: node 2 channel 0 is already used by joints[1].primary"),
    ("table x not increasing", _swap_table_x, "joints[3].encoder_to_degrees: x must be strictly increasing"),
    ("table y not monotonic", _set("joints[3].encoder_to_degrees.degrees", [57, 50, 41, 30, 0, -30, -41, -50, 60]),
     "joints[3].encoder_to_degrees: y must be strictly increasing or strictly decreasing"),
    ("table lengths differ", _set("joints[0].encoder_to_degrees.degrees", [57, 0, -57]),
     "joints[0].encoder_to_degrees: x and y must be lists of equal length"),
    ("table not numbers", _set("joints[0].encoder_to_degrees.ticks", ["a"] * 9), "joints[0].encoder_to_degrees: breakpoints must be lists of numbers"),
    ("table wrong keys", _set("joints[0].encoder_to_degrees", {"x": [0, 1], "y": [0, 1]}),
     "joints[0].encoder_to_degrees: expected a mapping with exactly the keys 'ticks' and 'degrees'"),
    ("limit beyond table", _set("joints[0].limits_deg.max", 60), "joints[0].limits_deg.max: 60 deg is outside the range of encoder_to_degrees (-57..57 deg)"),
    ("limits reversed", _set("joints[0].limits_deg.min", 56), "joints[0].limits_deg: min (56) must be below max (55)"),
    ("rate beyond duty", _set("joints[4].max_rate_deg_s", 35), "joints[4].max_rate_deg_s: 35 deg/s is more than max_duty (0.8) x rate_at_full_duty_deg_s (40)"),
    ("duty above one", _set("joints[0].max_duty", 1.5), "joints[0].max_duty: must be at most 1, got 1.5"),
    ("five joints", _joints(5), "joints: expected 6 joints (three orthogonal pairs), got 5"),
    ("joints not a list", _set("joints", {"a": 1}), "joints: expected a list, got dict"),
    ("joint not a mapping", _set("joints[0]", 3), "joints[0]: expected a mapping of keys, got int 3"),
    ("unknown CAN interface", _set("spool.can.interface", "sockcan"), "spool.can.interface: unknown value 'sockcan' (one of:"),
    ("odd bitrate", _set("spool.can.bitrate", 1234), "spool.can.bitrate: must be one of 10000, 20000"),
    ("velocity gain beyond firmware", _set("spool.velocity_kd", 6.0), "spool.velocity_kd: 6 exceeds mit_limits.kd_max (5)"),
    ("negative torque limit", _set("spool.mit_limits.torque_nm", -18), "spool.mit_limits.torque_nm: must be greater than 0, got -18"),
    ("odometer table decreasing", _set("spool.odometer_to_length_m", {"x": [0, 100], "y": [4, 0]}),
     "spool.odometer_to_length_m: deployed length must grow with the odometer"),
    ("watchdog zero", _set("spool.watchdog_timeout_ms", 0), "spool.watchdog_timeout_ms: must be greater than 0, got 0"),
    ("growth faster than motor", _set("growth.max_speed_m_s", 1.5),
     "growth.max_speed_m_s: 1.5 m/s needs 60.0 rad/s at the spool motor, above spool.mit_limits.velocity_rad_s (50)"),
    ("growth beyond length table", _set("growth.max_length_m", 5), "growth.max_length_m: 5 m is beyond the spool.odometer_to_length_m table (which ends at 4.23 m)"),
    ("pressure beyond regulator", _set("pressure.max_kpa", 300), "pressure.max_kpa: 300 kPa is outside command_volts_to_kpa (0..206.84 kPa)"),
    ("PWM cannot reach", _set("pressure.setpoint_pwm.full_scale_volts", 1.0), "pressure.max_kpa: 35 kPa needs 1.69 V but setpoint_pwm reaches only 1 V"),
    ("ADC cannot read", _set("pressure.feedback_adc.full_scale_volts", 1.0), "pressure.feedback_adc: full_scale_volts 1 V cannot read max_kpa (35 kPa)"),
    ("default above max", _set("pressure.default_kpa", 40), "pressure.default_kpa: must be at most 35, got 40"),
    ("regulator scale falling", _set("pressure.command_volts_to_kpa", {"x": [0, 10], "y": [206.84, 0]}),
     "pressure.command_volts_to_kpa: pressure must rise with voltage"),
    ("zero ADC counts", _set("pressure.feedback_adc.full_scale_counts", 0), "pressure.feedback_adc.full_scale_counts: must be in 1..16777216, got 0"),
    ("camera by /dev/video", _set("cameras[4].path", "/dev/video4"), "cameras[4].path: must start with /dev/v4l/by-path/"),
    ("camera name twice", _duplicate_camera_name, "cameras[5].name: 'pair1_cam4' is already used by cameras[4]"),
    ("camera index too high", _set("cameras[0].index", 19), "cameras[0].index: must be in 0..18, got 19"),
    ("camera index twice", _set("cameras[1].index", 0), "cameras[1].index: 0 is already used by cameras[0]"),
    ("robot model missing", _set("robot_model", "no_such_model.yaml"), "robot_model: file not found:"),
    ("pulse of zero ms", _set("joint_control.pulse_ms", 0), "joint_control.pulse_ms: must be in 1..10000, got 0"),
    ("no name", _set("name", DELETE), "name: missing"),
]


@pytest.mark.parametrize("mutate, expected", [case[1:] for case in BAD_CONFIGS], ids=[case[0] for case in BAD_CONFIGS])
def test_bad_config_names_its_key(mutate, expected):
    with pytest.raises(ConfigError) as err:
        RobotConfig.from_mapping(mutate(example_data()), base_dir=EXAMPLE_CONFIG.parent)
    assert str(err.value).startswith(expected), str(err.value)


def test_root_must_be_a_mapping():
    with pytest.raises(ConfigError, match=r"^robot config: expected a mapping of keys, got list"):
        RobotConfig.from_mapping([1, 2])


def test_load_reports_unreadable_and_invalid_files(tmp_path):
    with pytest.raises(ConfigError, match=r"missing.yaml: cannot read"):
        RobotConfig.load(tmp_path / "missing.yaml")
    broken = tmp_path / "broken.yaml"
    broken.write_text("joints: [unclosed\n")
    with pytest.raises(ConfigError, match=r"broken.yaml:2: not valid YAML"):
        RobotConfig.load(broken)


def test_robot_model_path_is_relative_to_the_config_file(tmp_path):
    (tmp_path / "models").mkdir()
    (tmp_path / "models" / "mine.yaml").write_text("{}\n")
    data = example_data()
    data["robot_model"] = "models/mine.yaml"
    path = tmp_path / "robot.yaml"
    path.write_text(yaml.safe_dump(data))
    assert RobotConfig.load(path).robot_model_path == (tmp_path / "models" / "mine.yaml").resolve()
