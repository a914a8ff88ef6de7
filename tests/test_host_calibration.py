"""Calibration: tables from recorded sweeps (binning, monotonicity) and writing them into a config."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from panovine.calibration import AUTHORS_JOINT_DEGREES, AUTHORS_JOINT_TICKS, CalibrationError, LookupTable
from panovine.host.calibration import (
    fit_table,
    joint_table_from_sweep,
    length_table_from_odometer,
    read_sweep_csv,
    write_tables,
)
from panovine.config_file import ConfigError
from panovine.host.config import EXAMPLE_CONFIG, RobotConfig

AUTHORS_DEG = LookupTable(tuple(map(float, AUTHORS_JOINT_TICKS)), tuple(map(float, AUTHORS_JOINT_DEGREES)))


def test_sweep_recovers_the_table_it_was_recorded_from():
    rng = np.random.default_rng(0)
    # A back-and-forth sweep: every angle visited several times, 0.3 deg measurement noise.
    ticks = np.concatenate([np.linspace(-49000, 49000, 400), np.linspace(49000, -49000, 400)])
    ticks = np.repeat(ticks, 2) + rng.normal(0, 30, ticks.size * 2)
    angles = AUTHORS_DEG(ticks) + rng.normal(0, 0.3, ticks.size)
    fit = joint_table_from_sweep(ticks, angles, bin_ticks=2500, fix_monotonic=True)
    assert not fit.table.increasing and fit.samples == ticks.size
    probe = np.linspace(-45000, 45000, 50)
    np.testing.assert_allclose(fit.table(probe), AUTHORS_DEG(probe), atol=0.6)
    assert fit.max_residual < 2.0
    assert "breakpoints from 1600 samples" in fit.summary()


def test_duplicates_are_averaged_per_bin_and_nan_dropped():
    fit = fit_table([100, 0, 0, 100, 0, np.nan, 5], [10, 1, 2, 12, 3, 7, np.nan], bin_width=50, name="t")
    assert fit.table.x == (0.0, 100.0) and fit.table.y == (2.0, 11.0)
    assert fit.samples == 5 and fit.max_residual == pytest.approx(1.0)


def test_non_monotonic_sweep_reports_where():
    with pytest.raises(CalibrationError, match=r"^j2: not strictly increasing between x=20 and x=30 \(y 3 then 2\)"):
        fit_table([0, 10, 20, 30, 40], [0, 1, 3, 2, 4], bin_width=1, name="j2")


def test_pooling_restores_monotonicity_and_says_where():
    fit = fit_table([0, 10, 20, 30, 40], [0, 1, 3, 2, 4], bin_width=1, name="j2", fix_monotonic=True)
    assert fit.table.x == (0.0, 10.0, 25.0, 40.0) and fit.table.y == (0.0, 1.0, 2.5, 4.0)
    assert fit.pooled_ranges == ((20.0, 30.0),)
    assert "pooled 1 non-monotonic ranges" in fit.summary()


@settings(max_examples=60, deadline=None)
@given(
    slope=st.floats(0.1, 10) | st.floats(-10, -0.1),
    noise=st.floats(0, 5),
    seed=st.integers(0, 2**31),
)
def test_pooled_fit_is_always_a_valid_table(slope, noise, seed):
    rng = np.random.default_rng(seed)
    x = rng.uniform(-100, 100, 200)
    y = slope * x + rng.normal(0, noise, x.size)
    fit = fit_table(x, y, bin_width=5, name="noisy", fix_monotonic=True)
    dy = np.diff(fit.table.y)
    assert np.all(dy > 0) if slope > 0 else np.all(dy < 0)
    assert fit.table.x[0] >= x.min() and fit.table.x[-1] <= x.max()


def test_too_few_bins_and_flat_data_are_refused():
    with pytest.raises(CalibrationError, match="at least 2 bins"):
        fit_table([1, 2, 3], [1, 2, 3], bin_width=100, name="t")
    with pytest.raises(CalibrationError, match="does not change"):
        fit_table([0, 10, 20], [5, 5, 5], bin_width=1, name="t")
    with pytest.raises(CalibrationError, match="3 x samples but 2 y samples"):
        fit_table([0, 1, 2], [0, 1], bin_width=1, name="t")


def test_length_table_must_increase():
    odometer = np.linspace(0, 169, 80)
    fit = length_table_from_odometer(odometer, odometer * 0.025, bin_rad=5)
    assert fit.table.increasing and fit.table(100.0) == pytest.approx(2.5)
    with pytest.raises(CalibrationError, match="not strictly increasing"):
        length_table_from_odometer(odometer, 4.0 - odometer * 0.02, bin_rad=5)


def test_read_sweep_csv(tmp_path):
    path = tmp_path / "sweep.csv"
    path.write_text("# joint 2, protractor\nticks,degrees\n-20000,30.1\n0,0\n20000,-29.8\n")
    x, y = read_sweep_csv(path)
    assert x.tolist() == [-20000, 0, 20000] and y.tolist() == [30.1, 0, -29.8]
    path.write_text("ticks,degrees\n0,0\n100,oops\n")
    with pytest.raises(CalibrationError, match=r"sweep.csv:3: could not convert"):
        read_sweep_csv(path)


def test_tables_written_back_into_the_config(tmp_path):
    path = tmp_path / "robot.yaml"
    shutil.copy(EXAMPLE_CONFIG, path)
    joint = LookupTable((-60000.0, 0.0, 60000.0), (58.0, 1.0, -58.0))
    length = LookupTable((0.0, 80.0, 170.0), (0.0, 2.1, 4.3))
    written = write_tables(path, joint_tables={2: joint}, length_table=length)
    reloaded = RobotConfig.load(path)
    assert reloaded.joints[2].encoder_to_angle.x == joint.x
    np.testing.assert_allclose(np.degrees(reloaded.joints[2].encoder_to_angle.y), joint.y)
    assert reloaded.spool.odometer_to_length.x == length.x and reloaded.spool.odometer_to_length.y == length.y
    assert reloaded.joints[1].encoder_to_angle == RobotConfig.load(EXAMPLE_CONFIG).joints[1].encoder_to_angle
    assert written.joints[2].encoder_to_angle == reloaded.joints[2].encoder_to_angle
    text = path.read_text()
    assert text.startswith("# PanoVine robot configuration")  # the leading comment block survives
    assert "templates" not in text and "&" not in text and "ticks: [-60000.0, 0.0, 60000.0]" in text


def test_a_table_that_breaks_the_config_is_not_written(tmp_path):
    path = tmp_path / "robot.yaml"
    shutil.copy(EXAMPLE_CONFIG, path)
    before = path.read_text()
    narrow = LookupTable((-10000.0, 10000.0), (20.0, -20.0))  # the joint limits (+-55 deg) fall outside it
    with pytest.raises(ConfigError, match=r"^joints\[4\]\.limits_deg\.min: -55 deg is outside"):
        write_tables(path, joint_tables={4: narrow})
    with pytest.raises(CalibrationError, match="no joint 6"):
        write_tables(path, joint_tables={6: narrow})
    assert path.read_text() == before
