"""Teleoperation joystick: a Logitech F710 read through Linux's joystick API (`/dev/input/jsN`).

    with Joystick("/dev/input/js0", TeleopMapping(config, model)) as pad:
        command = pad.poll()        # TeleopInput: RateAction, active segment, pressure steps, START/BACK

The device delivers 8-byte `struct js_event` records (linux/joystick.h): u32 time in ms, s16 value,
u8 type (1 button, 2 axis, | 0x80 for the initial state the driver reports on open), u8 number. Axes
run -32767..32767, y positive downwards; buttons are 0/1.

Mapping (BRIEF.md section 2): RT / LT select the next / previous segment (joint pair 0..2, clamped);
the right stick drives that segment's two joints (x: the yaw joint, pushing right turns right; y: the
pitch joint, pushing up lifts), the left stick's y the growth (up grows, down retracts); X lowers and A
raises the pressure by one step; START and BACK presses are passed on (teleop: begin or end an episode
as a success, end it as a failure). Stick values
within the dead zone count as zero and the rest is rescaled to reach full scale at the stop; full
deflection is the robot config's rate limit of that joint and its growth speed limit.

The F710's switch selects XInput (X, the default here: the xpad driver) or DirectInput (D: triggers are
buttons and the button numbers differ); `LAYOUTS` has both. If the device goes away (receiver pulled,
pad off) the sticks read zero, `connected` is False, and the reader reopens the device once a second.
"""

from __future__ import annotations

import errno
import os
import select
import struct
import threading
from dataclasses import dataclass

import numpy as np

from panovine.errors import UserError
from panovine.host.config import RobotConfig
from panovine.robot import NUM_JOINTS, RateAction
from panovine.robot_model import RobotModel

JS_EVENT = struct.Struct("<IhBB")  # time (ms), value, type, number
JS_EVENT_BUTTON, JS_EVENT_AXIS, JS_EVENT_INIT = 0x01, 0x02, 0x80
AXIS_FULL_SCALE = 32767
TRIGGER_PRESSED = 0  # an analog trigger counts as pressed past half its travel (-32767 is released) ...
TRIGGER_RELEASED = -16384  # ... and as released again below a quarter: no chatter around the threshold
DEFAULT_DEADZONE = 0.15  # F710 sticks rest within about 10% of centre
REOPEN_INTERVAL_S = 1.0
SEGMENTS = NUM_JOINTS // 2


class JoystickError(UserError, RuntimeError):
    """The joystick device cannot be used; one line for the user."""


@dataclass(frozen=True)
class JsEvent:
    time_ms: int
    value: int
    type: int  # JS_EVENT_BUTTON or JS_EVENT_AXIS, possibly | JS_EVENT_INIT
    number: int

    @property
    def is_init(self) -> bool:
        return bool(self.type & JS_EVENT_INIT)

    @property
    def is_axis(self) -> bool:
        return bool(self.type & JS_EVENT_AXIS)

    @property
    def is_button(self) -> bool:
        return bool(self.type & JS_EVENT_BUTTON)

    def pack(self) -> bytes:
        return JS_EVENT.pack(self.time_ms & 0xFFFFFFFF, self.value, self.type, self.number)


def take_events(buffer: bytearray) -> list[JsEvent]:
    """Remove every complete record from the front of `buffer` and return them; a partial record stays."""
    whole = len(buffer) - len(buffer) % JS_EVENT.size
    events = [JsEvent(*fields) for fields in JS_EVENT.iter_unpack(bytes(buffer[:whole]))]
    del buffer[:whole]
    return events


@dataclass(frozen=True)
class Trigger:
    """An LT/RT control: an analog axis (XInput) or a button (DirectInput)."""

    number: int
    is_axis: bool


@dataclass(frozen=True)
class PadLayout:
    name: str
    left_x: int
    left_y: int
    right_x: int
    right_y: int
    lt: Trigger
    rt: Trigger
    a: int
    x: int
    back: int
    start: int


XINPUT = PadLayout("xinput", left_x=0, left_y=1, right_x=3, right_y=4, lt=Trigger(2, True), rt=Trigger(5, True),
                   a=0, x=2, back=6, start=7)
DIRECTINPUT = PadLayout("directinput", left_x=0, left_y=1, right_x=2, right_y=3, lt=Trigger(6, False),
                        rt=Trigger(7, False), a=1, x=0, back=8, start=9)
LAYOUTS = {layout.name: layout for layout in (XINPUT, DIRECTINPUT)}


@dataclass(frozen=True)
class TeleopInput:
    """What the operator asks for at one poll."""

    rates: RateAction
    segment: int  # active joint pair, 0 nearest the base
    pressure_steps: int  # A presses minus X presses since the last poll
    start: bool  # START pressed since the last poll
    back: bool  # BACK pressed since the last poll
    connected: bool


def apply_deadzone(value: float, deadzone: float) -> float:
    """Zero within the dead zone, then linear up to +-1 at the stop."""
    magnitude = abs(value)
    if magnitude <= deadzone:
        return 0.0
    return float(np.sign(value) * min(1.0, (magnitude - deadzone) / (1.0 - deadzone)))


class TeleopMapping:
    """Joystick events -> `TeleopInput`. Pure state: feed it events, take the result once per control step."""

    def __init__(self, config: RobotConfig, model: RobotModel, layout: PadLayout = XINPUT,
                 deadzone: float = DEFAULT_DEADZONE):
        if not 0.0 <= deadzone < 1.0:
            raise ValueError(f"deadzone must be in [0, 1), got {deadzone}")
        self.layout, self.deadzone = layout, deadzone
        self.max_rates = np.array([j.max_rate for j in config.joints])
        self.max_growth = config.growth.max_speed
        axes = [j.axis for j in model.joints]
        self._segment_joints = []  # per segment: (yaw joint, pitch joint)
        for s in range(SEGMENTS):
            pair = {axes[2 * s]: 2 * s, axes[2 * s + 1]: 2 * s + 1}
            if set(pair) != {"yaw", "pitch"}:
                raise ValueError(f"segment {s}: joints {2 * s} and {2 * s + 1} must be one yaw and one pitch joint")
            self._segment_joints.append((pair["yaw"], pair["pitch"]))
        self.segment = 0
        self._axes: dict[int, int] = {}
        self._held: set[str] = set()  # triggers held down now
        self._pressure_steps = 0
        self._start = self._back = False
        self.connected = True

    def feed(self, event: JsEvent) -> None:
        lay = self.layout
        if event.is_axis:
            self._axes[event.number] = event.value
            for name, trigger, step in (("lt", lay.lt, -1), ("rt", lay.rt, +1)):
                if trigger.is_axis and trigger.number == event.number:
                    self._trigger(name, step, event.value > TRIGGER_PRESSED, event.value < TRIGGER_RELEASED, event.is_init)
        elif event.is_button:
            pressed = event.value != 0
            for name, trigger, step in (("lt", lay.lt, -1), ("rt", lay.rt, +1)):
                if not trigger.is_axis and trigger.number == event.number:
                    self._trigger(name, step, pressed, not pressed, event.is_init)
            if not pressed or event.is_init:
                return  # actions happen on a press, never on the state the driver reports at open
            if event.number == lay.a:
                self._pressure_steps += 1
            elif event.number == lay.x:
                self._pressure_steps -= 1
            elif event.number == lay.start:
                self._start = True
            elif event.number == lay.back:
                self._back = True

    def _trigger(self, name: str, step: int, pressed: bool, released: bool, initial: bool) -> None:
        if pressed and name not in self._held:
            self._held.add(name)
            if not initial:
                self.segment = min(max(self.segment + step, 0), SEGMENTS - 1)
        elif released:
            self._held.discard(name)

    def disconnected(self) -> None:
        """The device went away: sticks to zero (so nothing keeps moving), presses forgotten."""
        self._axes.clear()
        self._held.clear()
        self.connected = False

    def axis(self, number: int) -> float:
        """Stick position in [-1, 1] after the dead zone."""
        return apply_deadzone(self._axes.get(number, 0) / AXIS_FULL_SCALE, self.deadzone)

    def take(self) -> TeleopInput:
        """The current command; resets the presses counted since the last take."""
        lay = self.layout
        rates = np.zeros(NUM_JOINTS, np.float32)
        yaw, pitch = self._segment_joints[self.segment]
        rates[yaw] = -self.axis(lay.right_x) * self.max_rates[yaw]  # +yaw turns left; stick right turns right
        rates[pitch] = -self.axis(lay.right_y) * self.max_rates[pitch]  # stick up (negative y) lifts
        growth = -self.axis(lay.left_y) * self.max_growth
        out = TeleopInput(RateAction(growth_velocity=growth, joint_rates=rates), self.segment, self._pressure_steps,
                          self._start, self._back, self.connected)
        self._pressure_steps, self._start, self._back = 0, False, False
        return out


class Joystick:
    """Reads `device` in a daemon thread and feeds `mapping`; `poll()` takes the current command."""

    def __init__(self, device: str, mapping: TeleopMapping, reopen_interval: float = REOPEN_INTERVAL_S):
        self.device, self.mapping, self.reopen_interval = device, mapping, reopen_interval
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.events_read = 0
        self._fd = self._open()
        self._thread = threading.Thread(target=self._run, name=f"joystick {device}", daemon=True)
        self._thread.start()

    def _open(self) -> int:
        try:
            return os.open(self.device, os.O_RDONLY | os.O_NONBLOCK)
        except OSError as err:
            hint = ": is the F710's USB receiver plugged in and the pad switched on?" if err.errno == errno.ENOENT else ""
            raise JoystickError(f"cannot open joystick {self.device}: {err.strerror}{hint}") from None

    def poll(self) -> TeleopInput:
        with self._lock:
            return self.mapping.take()

    def _run(self) -> None:
        buffer = bytearray()
        while not self._stop.is_set():
            if self._fd < 0:
                self._stop.wait(self.reopen_interval)
                try:
                    self._fd = self._open()
                    with self._lock:
                        self.mapping.connected = True
                except JoystickError:
                    continue
            readable, _, _ = select.select([self._fd], [], [], 0.1)
            if not readable:
                continue
            try:
                data = os.read(self._fd, JS_EVENT.size * 64)
            except BlockingIOError:
                continue
            except OSError:  # ENODEV: unplugged
                data = b""
            if not data:  # the device (or the writer of a FIFO) is gone
                self._lost()
                buffer.clear()
                continue
            buffer += data
            events = take_events(buffer)
            with self._lock:
                for event in events:
                    self.mapping.feed(event)
                self.events_read += len(events)

    def _lost(self) -> None:
        os.close(self._fd)
        self._fd = -1
        with self._lock:
            self.mapping.disconnected()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1

    def __enter__(self) -> "Joystick":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
