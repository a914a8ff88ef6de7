"""Pressure: units, kPa <-> regulator volts <-> lead PWM/ADC counts, the safety clamp."""

from __future__ import annotations

import dataclasses

import pytest
from hypothesis import given
from hypothesis import strategies as st

from panovine.calibration import LookupTable
from panovine.host.config import load_example
from panovine.host.pressure import PressureScale, kpa_to_psi, psi_to_kpa

CONFIG = load_example().pressure  # 0-10 V <-> 0-206.84 kPa both ways, 12-bit PWM and ADC at 10 V, max 35 kPa
KPA_PER_COUNT = 206.84 / 4095


def test_psi_and_kpa():
    assert psi_to_kpa(1.0) == pytest.approx(6.894757, abs=1e-6)
    assert kpa_to_psi(206.84) == pytest.approx(30.0, abs=1e-3)


@given(st.floats(-1e6, 1e6))
def test_unit_round_trip(psi):
    assert kpa_to_psi(psi_to_kpa(psi)) == pytest.approx(psi, rel=1e-12, abs=1e-12)


def test_setpoint_chain():
    sp = PressureScale(CONFIG).setpoint(20.0)
    assert sp.volts == pytest.approx(20.0 / 206.84 * 10, abs=10 / 4095)
    assert sp.counts == round(20.0 / 206.84 * 4095)
    assert sp.kpa == pytest.approx(20.0, abs=KPA_PER_COUNT / 2) and not sp.clamped
    assert sp.millivolts == round(sp.volts * 1000)  # what PRESSURE_SETPOINT carries


@given(st.floats(0.0, 35.0))
def test_setpoint_is_within_half_a_count_and_in_range(kpa):
    sp = PressureScale(CONFIG).setpoint(kpa)
    assert 0 <= sp.counts <= 4095
    assert abs(sp.kpa - kpa) <= KPA_PER_COUNT / 2 + 1e-9
    assert not sp.clamped


@pytest.mark.parametrize("requested, applied", [(100.0, 35.0), (-5.0, 0.0)])
def test_setpoint_outside_the_safe_range_is_clamped(requested, applied):
    sp = PressureScale(CONFIG).setpoint(requested)
    assert sp.clamped and sp.kpa == pytest.approx(applied, abs=KPA_PER_COUNT)
    assert sp.message().startswith(f"pressure {requested:.1f} kPa limited to")


def test_nan_setpoint_is_refused():
    with pytest.raises(ValueError, match="NaN"):
        PressureScale(CONFIG).setpoint(float("nan"))


def test_feedback_counts_to_kpa():
    scale = PressureScale(CONFIG)
    assert scale.feedback_kpa(4095) == pytest.approx(206.84)
    assert scale.feedback_kpa(0) == 0.0
    assert scale.monitor_kpa(5.0) == pytest.approx(103.42)  # BUS_SNAPSHOT's feedback, in volts
    for kpa in (0.0, 3.3, 14.0, 35.0):
        assert scale.feedback_kpa(scale.feedback_counts(kpa)) == pytest.approx(kpa, abs=KPA_PER_COUNT / 2)


def test_joystick_steps_and_default():
    scale = PressureScale(CONFIG)
    assert scale.default().kpa == pytest.approx(14.0, abs=KPA_PER_COUNT)
    assert scale.step(14.0, 2).kpa == pytest.approx(16.0, abs=KPA_PER_COUNT)
    assert scale.step(34.5, 3).kpa == pytest.approx(35.0, abs=KPA_PER_COUNT)


def test_regulator_with_an_offset_and_a_different_lead():
    # A 1-9 V command input for 0-100 kPa, a 10-bit PWM whose amplifier reaches 9 V.
    config = dataclasses.replace(
        CONFIG,
        command_volts_to_kpa=LookupTable((1.0, 9.0), (0.0, 100.0)),
        setpoint_pwm=dataclasses.replace(CONFIG.setpoint_pwm, full_scale_counts=1023, full_scale_volts=9.0),
    )
    scale = PressureScale(config)
    assert scale.setpoint(0.0).volts == pytest.approx(1.0, abs=9 / 1023)
    assert scale.setpoint(0.0).counts == round(1.0 / 9.0 * 1023)
    assert scale.setpoint(35.0).volts == pytest.approx(1.0 + 35.0 / 100 * 8, abs=9 / 1023)
