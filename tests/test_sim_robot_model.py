"""The robot model: geometry from YAML, revealing order, encoder calibration, key-naming errors."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from panovine.calibration import authors_joint_table
from panovine.robot import NUM_CAMERAS, NUM_JOINTS, NUM_LOCAL_UNITS
from panovine.config_file import ConfigError
from panovine.robot_model import DEFAULT_MODEL_PATH, RobotModel

MODEL = RobotModel.load()


def _raw() -> dict:
    return yaml.safe_load(DEFAULT_MODEL_PATH.read_text())


def test_default_geometry_matches_the_brief():
    assert MODEL.body_length == 6.0 and MODEL.body_diameter == 0.16
    assert len(MODEL.joints) == NUM_JOINTS and len(MODEL.cameras) == NUM_CAMERAS
    assert len(MODEL.local_units) == NUM_LOCAL_UNITS
    s = MODEL.joint_s
    assert np.allclose(np.diff(s)[::2], 0.15)  # within a pair
    assert np.allclose(s[2::2] - s[:-2:2], 1.0)  # between pairs
    assert [j.axis for j in MODEL.joints] == ["yaw", "pitch"] * 3
    # one camera between the base and joint 0, six after each pair
    cams = MODEL.camera_s
    assert (cams < s[0]).sum() == 1
    for pair_end, next_joint in ((s[1], s[2]), (s[3], s[4]), (s[5], MODEL.body_length)):
        assert ((cams > pair_end) & (cams < next_joint)).sum() == 6
    assert np.isclose(np.rad2deg(MODEL.camera_tilt), 60.0)
    assert {c.facing for c in MODEL.cameras} == {"distal", "proximal"}


def test_cameras_are_revealed_one_by_one_from_the_base():
    lengths = np.linspace(0.0, MODEL.body_length, 600)
    revealed = np.array([MODEL.revealed_cameras(L) for L in lengths])
    counts = revealed.sum(axis=1)
    assert counts[0] == 0 and counts[-1] == NUM_CAMERAS
    assert np.all(np.diff(counts) >= 0)  # never hidden again while growing
    # Whenever a camera is out, every camera nearer the base is out too.
    for row in revealed:
        k = row.sum()
        assert row[:k].all() and not row[k:].any()
    assert MODEL.revealed_cameras(MODEL.cameras[4].s)[4]
    assert not MODEL.revealed_cameras(MODEL.cameras[4].s - 1e-6)[4]


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-0.99, 0.99), min_size=NUM_JOINTS, max_size=NUM_JOINTS))
def test_ticks_round_trip_through_the_calibration_tables(angles):
    angles = np.asarray(angles)
    ticks = MODEL.calibration.encoder_ticks(angles)
    assert ticks.dtype == np.int32 and ticks.shape == (2 * NUM_JOINTS,)
    assert np.array_equal(ticks[1::2], -ticks[::2])  # encoder b reads the negative of encoder a
    assert np.allclose(MODEL.calibration.joint_angles(ticks), angles, atol=1e-4)  # one tick of rounding


def test_ticks_follow_the_authors_table():
    table = authors_joint_table()
    ticks = MODEL.calibration.encoder_ticks(np.deg2rad([30, -41, 0, 50, -57, 10]))
    assert list(ticks[::2][:5]) == [-19972, 29944, 0, -39916, 49888]
    assert np.isclose(MODEL.calibration.joint_angles(ticks)[5], table(table.inverse(np.deg2rad(10))), atol=1e-4)


def test_per_joint_tables_are_used():
    data = _raw()
    data["calibration"]["joints"] = [{"ticks": [-1000, 1000], "degrees": [-10 * (i + 1), 10 * (i + 1)]} for i in range(6)]
    model = RobotModel.from_mapping(data)
    ticks = np.array([500, -500] * 6)
    assert np.allclose(np.rad2deg(model.calibration.joint_angles(ticks)), [5, 10, 15, 20, 25, 30])
    again = RobotModel.from_mapping(model.to_mapping())
    assert np.allclose(again.calibration.joint_angles(ticks), model.calibration.joint_angles(ticks))


def test_to_mapping_round_trips():
    again = RobotModel.from_mapping(MODEL.to_mapping())
    assert np.allclose(again.camera_s, MODEL.camera_s) and np.allclose(again.joint_limits, MODEL.joint_limits)
    assert [c.facing for c in again.cameras] == [c.facing for c in MODEL.cameras]
    assert np.allclose([c.azimuth for c in again.cameras], [c.azimuth for c in MODEL.cameras])


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda d: d["cameras"]["mounts"][3].__setitem__("facing", "up"), "cameras.mounts[3].facing: unknown value 'up'"),
        (lambda d: d["body"].pop("diameter"), "body.diameter: missing"),
        (lambda d: d["joints"][2].__setitem__("axsi", "yaw"), "joints[2].axsi: unknown key"),
        (lambda d: d["joints"].pop(), "joints: expected 6 entries, got 5"),
        (lambda d: d["joints"][4].__setitem__("s", 7.0), "joints[4].s: must lie on the body"),
        (lambda d: d["joints"][1].__setitem__("s", 0.2), "joints: material positions s must increase"),
        (lambda d: d["cameras"].__setitem__("tilt_deg", "steep"), "cameras.tilt_deg: expected a finite number"),
        (lambda d: d["calibration"].__setitem__("joints", [{"ticks": [0, 1], "degrees": [0, 1]}] * 5), "calibration.joints: expected 6"),
        (lambda d: d["calibration"].__setitem__("joints", [{"ticks": [1, 0], "degrees": [0, 1]}] * 6), "calibration.joints[0]"),
    ],
)
def test_errors_name_the_key(edit, message):
    data = copy.deepcopy(_raw())
    edit(data)
    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("]", r"\]")):
        RobotModel.from_mapping(data, source="robot_model.yaml")


def test_unreadable_file_is_a_clear_error(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        RobotModel.load(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("body: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        RobotModel.load(bad)
