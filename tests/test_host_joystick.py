"""Joystick: the js_event parser (property test), the F710 mapping, and the reader on a FIFO that the test
writes js_event bytes into, opened exactly like /dev/input/js0."""

from __future__ import annotations

import os

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from host_bus_support import wait_until
from panovine.host.config import load_example
from panovine.host.joystick import (
    DIRECTINPUT,
    JS_EVENT_AXIS,
    JS_EVENT_BUTTON,
    JS_EVENT_INIT,
    XINPUT,
    Joystick,
    JoystickError,
    JsEvent,
    TeleopMapping,
    apply_deadzone,
    take_events,
)
from panovine.robot_model import default_robot_model

CONFIG = load_example()  # max rate 20 deg/s per joint, growth 0.10 m/s
MODEL = default_robot_model()  # joints alternate yaw, pitch from the base
MAX_RATE = np.radians(20)


def axis(number: int, value: int, init: bool = False) -> JsEvent:
    return JsEvent(0, value, JS_EVENT_AXIS | (JS_EVENT_INIT if init else 0), number)


def button(number: int, pressed: bool, init: bool = False) -> JsEvent:
    return JsEvent(0, int(pressed), JS_EVENT_BUTTON | (JS_EVENT_INIT if init else 0), number)


def press(number: int) -> list[JsEvent]:
    return [button(number, True), button(number, False)]


events = st.builds(JsEvent, st.integers(0, 2**32 - 1), st.integers(-32768, 32767),
                   st.sampled_from([1, 2, 0x81, 0x82]), st.integers(0, 255))


@settings(max_examples=200)
@given(st.lists(events, max_size=30), st.lists(st.integers(1, 40), max_size=10))
def test_events_survive_any_split_into_reads(sent, cuts):
    data = b"".join(e.pack() for e in sent)
    buffer, received, start = bytearray(), [], 0
    for cut in [*cuts, len(data)]:  # reads of arbitrary sizes, as a pipe may deliver them
        buffer += data[start : start + cut]
        start += cut
        received += take_events(buffer)
    buffer += data[start:]
    received += take_events(buffer)
    assert received == sent and not buffer


def test_event_layout_is_the_kernel_struct():
    assert JsEvent(0x01020304, -2, JS_EVENT_AXIS, 5).pack() == bytes([4, 3, 2, 1, 0xFE, 0xFF, 2, 5])


@pytest.mark.parametrize("value, expected", [(0.1, 0.0), (-0.15, 0.0), (1.0, 1.0), (-1.0, -1.0), (0.575, 0.5)])
def test_deadzone_rescales_to_full_scale(value, expected):
    assert apply_deadzone(value, 0.15) == pytest.approx(expected)


def feed(mapping: TeleopMapping, *items) -> None:
    for item in items:
        for event in item if isinstance(item, list) else [item]:
            mapping.feed(event)


def test_right_stick_drives_the_active_segment_and_triggers_switch_it():
    m = TeleopMapping(CONFIG, MODEL)
    feed(m, axis(XINPUT.right_x, 32767), axis(XINPUT.right_y, -32767))  # right and up
    out = m.take()
    assert out.segment == 0
    np.testing.assert_allclose(out.rates.joint_rates, [-MAX_RATE, MAX_RATE, 0, 0, 0, 0], rtol=1e-6)  # yaw right, lift
    feed(m, axis(XINPUT.rt.number, 32767), axis(XINPUT.rt.number, -32767), axis(XINPUT.rt.number, 32767))  # RT twice
    assert m.take().segment == 2
    np.testing.assert_allclose(m.take().rates.joint_rates, [0, 0, 0, 0, -MAX_RATE, MAX_RATE], rtol=1e-6)
    feed(m, axis(XINPUT.rt.number, -32767), axis(XINPUT.rt.number, 32767))  # past the last segment: stays
    assert m.take().segment == 2
    feed(m, axis(XINPUT.lt.number, 32767))
    assert m.take().segment == 1


def test_trigger_has_hysteresis():
    m = TeleopMapping(CONFIG, MODEL)
    for value in (5000, -1000, 6000, -2000, 7000):  # wobbling around half travel: one press
        m.feed(axis(XINPUT.rt.number, value))
    assert m.take().segment == 1
    feed(m, axis(XINPUT.rt.number, -20000), axis(XINPUT.rt.number, 5000))  # released below a quarter, pressed again
    assert m.take().segment == 2


def test_left_stick_grows_and_buttons_step_pressure_and_are_reported():
    m = TeleopMapping(CONFIG, MODEL)
    feed(m, axis(XINPUT.left_y, -32767), press(XINPUT.a), press(XINPUT.a), press(XINPUT.x))
    out = m.take()
    assert out.rates.growth_velocity == pytest.approx(0.10)
    assert out.pressure_steps == 1 and not out.start and not out.back
    assert m.take().pressure_steps == 0  # counted once
    feed(m, axis(XINPUT.left_y, 32767), press(XINPUT.back))
    out = m.take()
    assert out.rates.growth_velocity == pytest.approx(-0.10) and out.back and not out.start
    feed(m, press(XINPUT.start))
    out = m.take()
    assert out.start and not out.back
    assert not m.take().start  # reported once
    feed(m, axis(XINPUT.left_y, 3000))  # within the dead zone
    assert m.take().rates.growth_velocity == 0.0


def test_initial_state_events_set_positions_but_press_nothing():
    m = TeleopMapping(CONFIG, MODEL)
    feed(m, button(XINPUT.start, True, init=True), button(XINPUT.a, True, init=True),
         axis(XINPUT.rt.number, 32767, init=True), axis(XINPUT.left_y, -32767, init=True))
    out = m.take()
    assert not out.start and out.pressure_steps == 0 and out.segment == 0
    assert out.rates.growth_velocity == pytest.approx(0.10)
    feed(m, axis(XINPUT.rt.number, 20000))  # still the same press of RT
    assert m.take().segment == 0


def test_directinput_layout_has_trigger_buttons():
    m = TeleopMapping(CONFIG, MODEL, layout=DIRECTINPUT)
    feed(m, press(DIRECTINPUT.rt.number), axis(DIRECTINPUT.right_x, -32767), press(DIRECTINPUT.a))
    out = m.take()
    assert out.segment == 1 and out.pressure_steps == 1
    np.testing.assert_allclose(out.rates.joint_rates, [0, 0, MAX_RATE, 0, 0, 0], rtol=1e-6)


def test_reader_on_a_fifo_maps_written_events_and_zeroes_when_the_device_goes(tmp_path):
    path = tmp_path / "js0"
    os.mkfifo(path)
    with Joystick(str(path), TeleopMapping(CONFIG, MODEL), reopen_interval=0.02) as pad:
        writer = os.open(path, os.O_WRONLY)
        try:
            os.write(writer, b"".join(e.pack() for e in [axis(XINPUT.left_y, -32767, init=True), button(XINPUT.a, False, init=True)]))
            wait_until(lambda: pad.events_read >= 2, 5, "the initial state")
            data = b"".join(e.pack() for e in [axis(XINPUT.rt.number, 32767), *press(XINPUT.a), axis(XINPUT.right_y, -32767)])
            os.write(writer, data[:11])  # a read may end inside a record
            os.write(writer, data[11:])
            wait_until(lambda: pad.events_read >= 6, 5, "the moves")
            out = pad.poll()
            assert out.connected and out.segment == 1 and out.pressure_steps == 1
            assert out.rates.growth_velocity == pytest.approx(0.10)
            np.testing.assert_allclose(out.rates.joint_rates, [0, 0, 0, MAX_RATE, 0, 0], rtol=1e-6)
        finally:
            os.close(writer)
        wait_until(lambda: not pad.poll().connected, 5, "the lost device")
        out = pad.poll()
        assert out.rates.growth_velocity == 0.0 and not out.rates.joint_rates.any()


def test_missing_device_is_one_clear_error(tmp_path):
    with pytest.raises(JoystickError, match=r"cannot open joystick .*js9: No such file or directory: is the F710's USB receiver"):
        Joystick(str(tmp_path / "js9"), TeleopMapping(CONFIG, MODEL))
