"""The growth spool: a CubeMars AK80-9 in MIT mode on CAN (python-can: socketcan, gs_usb, slcan; virtual).

Growth is velocity control (kp = 0, kd = `velocity_kd`, v_des from the requested growth speed through
the spool radius, gear and the payout-per-length of eversion). Zero growth is a hold: `hold()` captures the
unwrapped position once and from then on sends a position stiffness (`hold_kp`, with `velocity_kd` as
damping) about it, so neither the velocity field's half-step bias (+0.0122 rad/s: zero is not a code) nor
the body's pull on the spool can make it creep; a load only deflects it by load / hold_kp. Replies are
decoded on python-can's notifier thread; the reported position wraps at +-P_MAX, so it is unwrapped into a
multi-turn odometer.

Safety: a watchdog thread expects a command at least every `watchdog_timeout`; when the host loop
stalls it sends a zero-torque command, then exit-motor-mode, and refuses further commands until
`enter()` is called again. A motor that reports an error code raises `SpoolMotorFault` on the next call.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import can

from panovine.errors import UserError
from panovine.host.ak80 import (
    ENTER_MOTOR_MODE,
    EXIT_MOTOR_MODE,
    REPLY_FULL_BYTES,
    REPLY_SHORT_BYTES,
    SET_ZERO,
    ZERO_TORQUE,
    MitCommand,
    MitReply,
    decode_reply,
    describe_error,
    encode_command,
)
from panovine.host.config import GrowthConfig, SpoolConfig


class SpoolError(UserError, RuntimeError):
    """The spool motor cannot be used: no interface, no reply, watchdog tripped."""


class SpoolMotorFault(SpoolError):
    def __init__(self, motor_id: int, code: int, temperature_c: int | None):
        temp = "" if temperature_c is None else f", motor at {temperature_c} °C"
        super().__init__(f"spool motor (CAN id {motor_id}) reports {describe_error(code)}{temp}")
        self.code = code


class PositionUnwrapper:
    """Multi-turn position from readings that wrap with `period`. Correct while consecutive readings
    are less than half a period apart (at 50 rad/s and a 25 rad period: replies at least every 0.25 s)."""

    def __init__(self, period: float):
        self.period = period
        self.turns = 0
        self._last: float | None = None

    def update(self, wrapped: float) -> float:
        if self._last is not None:
            jump = wrapped - self._last
            if jump > self.period / 2:
                self.turns -= 1
            elif jump < -self.period / 2:
                self.turns += 1
        self._last = wrapped
        return wrapped + self.turns * self.period

    def reset(self) -> None:
        self.turns, self._last = 0, None


@dataclass(frozen=True)
class SpoolState:
    received_at: float  # host monotonic time of the reply
    position: float  # rad, unwrapped motor output position (since power-up or the last set_zero)
    velocity: float  # rad/s
    torque: float  # N·m
    temperature_c: int | None
    error_code: int | None
    odometer: float  # rad of rotation in the payout direction
    deployed_length: float  # m, through the odometer calibration table


@dataclass(frozen=True)
class GrowthCommand:
    requested: float  # m/s
    applied: float  # m/s after the growth limits
    motor_velocity: float  # rad/s sent to the motor
    limited_by: str | None = None  # why applied differs from requested

    def message(self) -> str | None:
        if self.limited_by is None:
            return None
        return f"growth {self.requested:+.3f} m/s limited to {self.applied:+.3f} m/s ({self.limited_by})"


def open_can_bus(config: SpoolConfig) -> can.BusABC:
    c = config.can
    try:
        return can.Bus(interface=c.interface, channel=c.channel, bitrate=c.bitrate)
    except (can.CanError, OSError, ValueError, ImportError) as err:
        raise SpoolError(f"cannot open CAN interface {c.interface} channel {c.channel!r} at {c.bitrate} bit/s: {err}") from None


# Hold stiffness, N·m/rad at the motor output: the body's pull on the spool (14 kPa over a 0.16 m tube on a
# 5 cm radius: about 14 N·m) then deflects a hold by about 0.3 rad; with velocity_kd = 2 and the rotor plus
# spool inertia the loop is well damped.
DEFAULT_HOLD_KP = 50.0


class SpoolMotor:
    """Use as a context manager: leaving it stops the motor and exits motor mode."""

    def __init__(self, config: SpoolConfig, growth: GrowthConfig, bus: can.BusABC | None = None, *,
                 hold_kp: float = DEFAULT_HOLD_KP):
        if not 0 < hold_kp <= config.limits.kp_max:
            raise SpoolError(f"hold_kp {hold_kp:g} must be in (0, {config.limits.kp_max:g}] (the motor's kp range)")
        self.config, self.growth, self.hold_kp = config, growth, hold_kp
        self._hold_at: float | None = None  # unwrapped position held since the last hold() after another command
        self._owns_bus = bus is None
        self.bus = open_can_bus(config) if bus is None else bus
        self._send_lock = threading.Lock()
        self._mode_lock = threading.RLock()  # motor-mode changes and the commands that depend on it
        self._state_lock = threading.Condition()
        self._unwrapper = PositionUnwrapper(2 * config.limits.position_rad)
        self._state: SpoolState | None = None
        self._replies = 0
        self._in_motor_mode = False
        self._tripped: str | None = None
        self._last_command = time.monotonic()
        self._stop = threading.Event()
        self._notifier = can.Notifier(self.bus, [self._on_message], timeout=0.05)  # recv timeout: quick close()
        self._watchdog = threading.Thread(target=self._watch, name="spool-watchdog", daemon=True)
        self._watchdog.start()

    # --- lifecycle --------------------------------------------------------------------------------

    def enter(self) -> SpoolState:
        """Enter motor mode and wait for the motor's reply (it holds zero torque until commanded)."""
        with self._state_lock:
            seen = self._replies
        with self._mode_lock:
            self._tripped = None
            self._hold_at = None  # the motor may have moved while it was limp
            self._last_command = time.monotonic()
            self._send(ENTER_MOTOR_MODE)
            self._in_motor_mode = True
        return self.wait_for_reply(after=seen)

    def exit(self) -> None:
        """Zero torque, then leave motor mode (the motor goes limp)."""
        with self._mode_lock:
            if self._in_motor_mode:
                self._in_motor_mode = False
                self._send(encode_command(ZERO_TORQUE, self.config.limits))
                self._send(EXIT_MOTOR_MODE)

    def set_zero(self) -> SpoolState:
        """Make the current position zero (odometer restarts at 0); only outside motor mode."""
        if self._in_motor_mode:
            raise SpoolError("set_zero needs the motor out of motor mode: call exit() first")
        with self._state_lock:
            seen = self._replies
            self._unwrapper.reset()
        self._send(SET_ZERO)
        return self.wait_for_reply(after=seen)

    def close(self) -> None:
        """Idempotent."""
        if self._stop.is_set():
            return
        try:
            self.exit()
        finally:
            self._stop.set()
            self._watchdog.join(timeout=2.0)
            self._notifier.stop()
            if self._owns_bus:
                self.bus.shutdown()

    def __enter__(self) -> "SpoolMotor":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- commands ---------------------------------------------------------------------------------

    def command(self, command: MitCommand) -> None:
        """One raw MIT command (clamped to the configured limits); counts as the host being alive."""
        with self._mode_lock:
            self._hold_at = None
            self._send_command(command)

    def _send_command(self, command: MitCommand) -> None:
        self._check_can_command()
        self._last_command = time.monotonic()
        self._send(encode_command(command.clamped(self.config.limits), self.config.limits))

    def set_motor_velocity(self, rad_s: float) -> None:
        self.command(MitCommand(velocity=rad_s, kd=self.config.velocity_kd))

    def set_growth_velocity(self, m_s: float) -> GrowthCommand:
        """Deployed-length rate, m/s (negative retracts), within the growth limits."""
        self._check_can_command()
        applied, limited_by = max(-self.growth.max_speed, min(self.growth.max_speed, m_s)), None
        if applied != m_s:
            limited_by = "max growth speed"
        length = self.state().deployed_length
        if applied > 0 and length >= self.growth.max_length:
            applied, limited_by = 0.0, f"at max length {self.growth.max_length:g} m"
        elif applied < 0 and length <= self.config.odometer_to_length.y_range[0]:
            applied, limited_by = 0.0, "fully retracted"
        motor_velocity = self.config.motor_velocity_for_growth(applied)
        if applied == 0.0:
            self.hold()  # not velocity 0, which is not a code and creeps under load
        else:
            self.set_motor_velocity(motor_velocity)
        return GrowthCommand(requested=m_s, applied=applied, motor_velocity=motor_velocity, limited_by=limited_by)

    def hold(self) -> None:
        """Stop growth and hold the spool where it is: the unwrapped position at the first hold() after any
        other command, with stiffness `hold_kp` and damping `velocity_kd`; later calls keep that target."""
        with self._mode_lock:
            state = self.state() if self._in_motor_mode else None  # (raises SpoolMotorFault like any command)
            if self._hold_at is None and state is not None:
                self._hold_at = state.position
            target = self._hold_at if self._hold_at is not None else 0.0
            # The motor compares p_des with its own wrapped position: send the target in the turn the motor
            # is in now (clamped at the wrap by the encoding, which keeps the torque's sign right).
            with self._state_lock:
                in_motor_turn = target - self._unwrapper.turns * self._unwrapper.period
            self._send_command(MitCommand(position=in_motor_turn, kp=self.hold_kp, kd=self.config.velocity_kd))

    @property
    def hold_position(self) -> float | None:
        """The unwrapped position being held (None while another command is in force)."""
        return self._hold_at

    def _check_can_command(self) -> None:
        if self._tripped is not None:
            raise SpoolError(self._tripped)
        if not self._in_motor_mode:
            raise SpoolError("spool motor is not in motor mode: call enter() first")
        self.state()  # raises SpoolMotorFault

    def _send(self, data: bytes) -> None:
        message = can.Message(arbitration_id=self.config.motor_id, data=data, is_extended_id=False)
        try:
            with self._send_lock:
                self.bus.send(message, timeout=0.1)
        except can.CanError as err:
            raise SpoolError(f"CAN send to spool motor (id {self.config.motor_id}) failed: {err}") from None

    # --- replies ----------------------------------------------------------------------------------

    def _on_message(self, message: can.Message) -> None:
        if (message.is_extended_id or message.arbitration_id != self.config.reply_id
                or len(message.data) not in (REPLY_SHORT_BYTES, REPLY_FULL_BYTES) or message.data[0] != self.config.motor_id):
            return
        reply = decode_reply(message.data, self.config.limits, self.config.reply_temperature_offset_c)
        with self._state_lock:
            self._state = self._state_from(reply, time.monotonic())
            self._replies += 1
            self._state_lock.notify_all()

    def _state_from(self, reply: MitReply, now: float) -> SpoolState:
        position = self._unwrapper.update(reply.position)
        odometer = self.config.payout_direction * position
        return SpoolState(
            received_at=now,
            position=position,
            velocity=reply.velocity,
            torque=reply.torque,
            temperature_c=reply.temperature_c,
            error_code=reply.error_code,
            odometer=odometer,
            deployed_length=self.config.odometer_to_length(odometer),
        )

    def state(self) -> SpoolState:
        """The latest reply; raises SpoolMotorFault when the motor reports an error."""
        with self._state_lock:
            state = self._state
        if state is None:
            raise SpoolError(f"no reply from spool motor (CAN id {self.config.motor_id}) yet")
        if state.error_code:
            raise SpoolMotorFault(self.config.motor_id, state.error_code, state.temperature_c)
        return state

    def wait_for_reply(self, after: int | None = None, timeout: float | None = None) -> SpoolState:
        """Block until a reply newer than the `after`-th arrives (default: the next one)."""
        timeout = self.config.reply_timeout if timeout is None else timeout
        with self._state_lock:
            target = self._replies if after is None else after
            if not self._state_lock.wait_for(lambda: self._replies > target, timeout=timeout):
                c = self.config
                raise SpoolError(
                    f"no reply from spool motor (CAN id {c.motor_id}) on {c.can.interface} {c.can.channel} within "
                    f"{timeout:g} s: check power, wiring, termination, bitrate {c.can.bitrate} and the motor id"
                )
        return self.state()

    @property
    def replies(self) -> int:
        with self._state_lock:
            return self._replies

    @property
    def watchdog_tripped(self) -> bool:
        return self._tripped is not None

    # --- watchdog ---------------------------------------------------------------------------------

    def _watch(self) -> None:
        timeout = self.config.watchdog_timeout
        while not self._stop.wait(timeout / 5):
            with self._mode_lock:
                silent = time.monotonic() - self._last_command
                if not (self._in_motor_mode and silent > timeout):
                    continue
                self._tripped = (f"spool watchdog tripped: no command for {silent:.2f} s (limit {timeout:g} s); "
                                 f"torque off and motor mode exited, call enter() to resume")
                try:
                    self.exit()
                except SpoolError:
                    pass  # the bus is gone as well: nothing more the host can send
