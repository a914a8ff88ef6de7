"""CubeMars AK80-9 "MIT mode" CAN codec, and a simulated AK80-9 for tests and the simulator.

Frames are CAN 2.0A (11-bit ids), 8 data bytes, 1 Mbit/s by default.

- Special frames to the motor's id: seven 0xFF then 0xFC (enter motor mode), 0xFD (exit motor mode,
  the motor goes limp) or 0xFE (current position becomes zero).
- Command to the motor's id: five unsigned fields packed big-endian, most significant bit first:
  position 16 bits | velocity 12 | kp 12 | kd 12 | feed-forward torque 12  (= 64 bits).
- Reply, sent to the motor's master id (0 by default; some V1.x firmware uses the motor's own id) after
  every frame the motor receives:
  motor id 8 | position 16 | velocity 12 | torque 12, then on newer firmware a temperature byte
  (deg C + offset) and an error-code byte (8 bytes in all; older firmware sends the first 6).

Each field maps the range [min, max] linearly onto 0 .. 2^bits - 1. The ranges are firmware-dependent,
so they come from the robot config (`MitLimits`); host and motor must agree or the motor decodes other
values than were sent. The motor applies tau = kp (p_des - p) + kd (v_des - v) + tau_ff, clamped to
the torque limit. The reported position wraps at +-position limit (see `spool.PositionUnwrapper`).

Zero is not a code of the symmetric fields: 2^bits codes span the range, so zero falls halfway between
two of them. This codec rounds half up, so a zero position, velocity or torque is sent half a step high
(`MitLimits.zero_bias`); with the AK80-9 limits: position +0.000191 rad, velocity +0.0122 rad/s, torque
+0.00440 N·m. kp and kd start at 0 and encode zero exactly. A velocity-only "stop" (kp = 0) therefore
creeps at the velocity bias plus whatever load torque / kd allows; `SpoolMotor.hold()` holds a position
with stiffness instead.

No command encodes to a special frame: the first seven bytes are all 0xFF only when position, velocity,
kp and kd are all at their maximum codes and the torque code is 0xF00 or more, and then `encode_command`
sends kd one code lower (5 -> 4.99878 N·m·s/rad with the AK80-9 limits), whatever the last byte.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass

import can

ENTER_MOTOR_MODE = bytes([0xFF] * 7 + [0xFC])
EXIT_MOTOR_MODE = bytes([0xFF] * 7 + [0xFD])
SET_ZERO = bytes([0xFF] * 7 + [0xFE])
SPECIAL_FRAMES = {ENTER_MOTOR_MODE: "enter motor mode", EXIT_MOTOR_MODE: "exit motor mode", SET_ZERO: "set zero"}

POSITION_BITS, VELOCITY_BITS, GAIN_BITS, TORQUE_BITS = 16, 12, 12, 12
REPLY_SHORT_BYTES, REPLY_FULL_BYTES = 6, 8

# The reply's error byte, as far as a source could be checked. CubeMars's tables differ between firmware
# versions and between its MIT and servo modes (other tables in circulation read 6 as MOSFET
# over-temperature and add 7 for a locked rotor), so only these meanings are given, each with its source;
# every code is reported with its raw number, and a code without a checked meaning as the number alone.
_MIT_ERRORS_AK80_9 = "neurobionics/TMotorCANControl, src/TMotorCANControl/mit_can.py, MIT_Params['ERROR_CODES'] (AK80-9, MIT mode)"
FAULT_MEANINGS: dict[int, tuple[str, str]] = {  # code -> (meaning, source)
    1: ("over-temperature", _MIT_ERRORS_AK80_9),
    2: ("over-current", _MIT_ERRORS_AK80_9),
    3: ("over-voltage", _MIT_ERRORS_AK80_9),
    4: ("under-voltage", _MIT_ERRORS_AK80_9),
    5: ("encoder fault", _MIT_ERRORS_AK80_9),
    6: ("phase current unbalance (the hardware may be damaged)", _MIT_ERRORS_AK80_9),
}


def describe_error(code: int) -> str:
    """The error byte for people: always its raw number, and its meaning where a source gives one."""
    if code == 0:
        return "no fault (0)"
    found = FAULT_MEANINGS.get(code)
    if found is None:
        return f"error code {code} (no checked meaning for this code: see the motor firmware's manual)"
    return f"error code {code}: {found[0]}"


class Ak80Error(ValueError):
    """A frame that cannot be encoded or decoded."""


@dataclass(frozen=True)
class MitLimits:
    """Field ranges the motor firmware uses (defaults: current AK80-9 firmware). Symmetric for
    position, velocity and torque; gains run from 0."""

    position_rad: float = 12.5
    velocity_rad_s: float = 50.0
    torque_nm: float = 18.0
    kp_max: float = 500.0
    kd_max: float = 5.0

    def step(self, field: str) -> float:
        """Quantisation step of one field (position, velocity, kp, kd, torque)."""
        low, high, bits = self.field_range(field)
        return (high - low) / ((1 << bits) - 1)

    def zero_bias(self, field: str) -> float:
        """What a zero in this field encodes to: half a step high for the symmetric fields, 0 for the gains."""
        low, high, bits = self.field_range(field)
        return code_to_float(float_to_code(0.0, low, high, bits), low, high, bits)

    def field_range(self, field: str) -> tuple[float, float, int]:
        """(low, high, bits) of one field."""
        ranges = {
            "position": (-self.position_rad, self.position_rad, POSITION_BITS),
            "velocity": (-self.velocity_rad_s, self.velocity_rad_s, VELOCITY_BITS),
            "kp": (0.0, self.kp_max, GAIN_BITS),
            "kd": (0.0, self.kd_max, GAIN_BITS),
            "torque": (-self.torque_nm, self.torque_nm, TORQUE_BITS),
        }
        return ranges[field]


@dataclass(frozen=True)
class MitCommand:
    position: float = 0.0  # rad, desired
    velocity: float = 0.0  # rad/s, desired
    kp: float = 0.0  # N·m/rad
    kd: float = 0.0  # N·m·s/rad
    torque: float = 0.0  # N·m, feed-forward

    def clamped(self, limits: MitLimits) -> "MitCommand":
        return MitCommand(
            position=_clamp(self.position, -limits.position_rad, limits.position_rad),
            velocity=_clamp(self.velocity, -limits.velocity_rad_s, limits.velocity_rad_s),
            kp=_clamp(self.kp, 0.0, limits.kp_max),
            kd=_clamp(self.kd, 0.0, limits.kd_max),
            torque=_clamp(self.torque, -limits.torque_nm, limits.torque_nm),
        )


ZERO_TORQUE = MitCommand()  # kp = kd = 0 and no feed-forward: the motor applies no torque


@dataclass(frozen=True)
class MitReply:
    motor_id: int
    position: float  # rad, wrapped into [-position limit, +position limit]
    velocity: float  # rad/s
    torque: float  # N·m (the firmware's estimate from the q-axis current)
    temperature_c: int | None = None  # None on firmware that sends 6-byte replies
    error_code: int | None = None

    @property
    def faulted(self) -> bool:
        return bool(self.error_code)


def _clamp(value: float, low: float, high: float) -> float:
    return min(max(value, low), high)


def float_to_code(value: float, low: float, high: float, bits: int) -> int:
    """Nearest code for value (clamped to the range), halves rounded up. Rounding, not truncation, keeps 0
    within half a step: truncation would bias a zero-torque command one step negative."""
    if not math.isfinite(value):
        raise Ak80Error(f"cannot encode {value!r}: MIT fields must be finite")
    top = (1 << bits) - 1
    return min(max(math.floor((value - low) / (high - low) * top + 0.5), 0), top)


def code_to_float(code: int, low: float, high: float, bits: int) -> float:
    return low + code * (high - low) / ((1 << bits) - 1)


def _codes(values: dict[str, float], limits: MitLimits) -> dict[str, int]:
    return {name: float_to_code(value, *limits.field_range(name)) for name, value in values.items()}


_SPECIAL_PREFIX = bytes([0xFF] * 7)


def encode_command(command: MitCommand, limits: MitLimits) -> bytes:
    """The 8 bytes of an MIT command; never one of the special frames (see the module docstring)."""
    c = _codes(
        {"position": command.position, "velocity": command.velocity, "kp": command.kp, "kd": command.kd, "torque": command.torque},
        limits,
    )
    data = _pack_command(c)
    if data[:7] == _SPECIAL_PREFIX:  # FF FF FF FF FF FF FF xx: enter, exit, set zero (and room for more)
        c["kd"] -= 1
        data = _pack_command(c)
    return data


def _pack_command(c: dict[str, int]) -> bytes:
    packed = c["position"] << 48 | c["velocity"] << 36 | c["kp"] << 24 | c["kd"] << 12 | c["torque"]
    return packed.to_bytes(8, "big")


def decode_command(data: bytes, limits: MitLimits) -> MitCommand:
    """What the motor reads from a command frame (the simulated motor uses this)."""
    if len(data) != 8 or bytes(data) in SPECIAL_FRAMES:
        raise Ak80Error(f"not an MIT command frame: {bytes(data).hex(' ')}")
    packed = int.from_bytes(data, "big")
    field = {
        "position": packed >> 48,
        "velocity": (packed >> 36) & 0xFFF,
        "kp": (packed >> 24) & 0xFFF,
        "kd": (packed >> 12) & 0xFFF,
        "torque": packed & 0xFFF,
    }
    return MitCommand(**{name: code_to_float(code, *limits.field_range(name)) for name, code in field.items()})


def encode_reply(reply: MitReply, limits: MitLimits, temperature_offset_c: int = 40) -> bytes:
    """Reply bytes as the motor sends them: 6 bytes when the reply has no temperature/error fields."""
    if not 0 <= reply.motor_id <= 0xFF:
        raise Ak80Error(f"motor id {reply.motor_id} does not fit the reply's id byte")
    c = _codes({"position": reply.position, "velocity": reply.velocity, "torque": reply.torque}, limits)
    packed = reply.motor_id << 40 | c["position"] << 24 | c["velocity"] << 12 | c["torque"]
    head = packed.to_bytes(REPLY_SHORT_BYTES, "big")
    if reply.temperature_c is None and reply.error_code is None:
        return head
    temperature = min(max((reply.temperature_c or 0) + temperature_offset_c, 0), 0xFF)
    return head + bytes([temperature, (reply.error_code or 0) & 0xFF])


def decode_reply(data: bytes, limits: MitLimits, temperature_offset_c: int = 40) -> MitReply:
    if len(data) not in (REPLY_SHORT_BYTES, REPLY_FULL_BYTES):
        raise Ak80Error(f"an MIT reply has 6 or 8 bytes, got {len(data)}: {bytes(data).hex(' ')}")
    packed = int.from_bytes(data[:REPLY_SHORT_BYTES], "big")
    full = len(data) == REPLY_FULL_BYTES
    return MitReply(
        motor_id=packed >> 40,
        position=code_to_float((packed >> 24) & 0xFFFF, *limits.field_range("position")),
        velocity=code_to_float((packed >> 12) & 0xFFF, *limits.field_range("velocity")),
        torque=code_to_float(packed & 0xFFF, *limits.field_range("torque")),
        temperature_c=data[6] - temperature_offset_c if full else None,
        error_code=data[7] if full else None,
    )


def wrap_position(position: float, limit: float) -> float:
    """Into [-limit, limit): what the firmware reports for a multi-turn position."""
    return (position + limit) % (2 * limit) - limit


class SimulatedAK80:
    """A small plant behind the MIT protocol: rotor + spool inertia, viscous damping, an external load
    torque, the MIT law clamped to the torque limit, replies after every received frame.

    Use `handle(data)` + `advance(dt)` to drive it in virtual time (the simulator), or `serve(bus)` to run
    it in real time on a python-can bus (tests, the full-stack simulation).
    """

    SUBSTEP_S = 2e-4  # keeps semi-implicit Euler stable for kp up to 500 and kd up to 5 at this inertia

    def __init__(
        self,
        motor_id: int = 1,
        reply_id: int = 0,
        limits: MitLimits = MitLimits(),
        inertia_kg_m2: float = 0.01,
        damping_nm_s: float = 0.02,
        temperature_offset_c: int = 40,
        reply_bytes: int = REPLY_FULL_BYTES,
    ):
        if reply_bytes not in (REPLY_SHORT_BYTES, REPLY_FULL_BYTES):
            raise ValueError("reply_bytes must be 6 (older firmware) or 8")
        self.motor_id, self.reply_id, self.limits = motor_id, reply_id, limits
        self.inertia, self.damping = inertia_kg_m2, damping_nm_s
        self.temperature_offset_c, self.reply_bytes = temperature_offset_c, reply_bytes
        self.position = 0.0  # rad, true multi-turn position of the output shaft
        self.velocity = 0.0  # rad/s
        self.torque = 0.0  # N·m, last applied motor torque
        self.load_torque = 0.0  # N·m, external (e.g. body tension on the spool)
        self.temperature_c = 30
        self.fault_code = 0  # set non-zero to make the motor report a fault (it then goes limp)
        self.in_motor_mode = False
        self.zero_offset = 0.0
        self.command = ZERO_TORQUE
        self.frames_received = 0
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    @property
    def reported_position(self) -> float:
        return wrap_position(self.position - self.zero_offset, self.limits.position_rad)

    def _motor_torque(self) -> float:
        if not self.in_motor_mode or self.fault_code:
            return 0.0
        c = self.command
        tau = c.kp * (c.position - self.reported_position) + c.kd * (c.velocity - self.velocity) + c.torque
        return _clamp(tau, -self.limits.torque_nm, self.limits.torque_nm)

    def advance(self, dt: float) -> None:
        """Integrate the plant for dt seconds under the last command."""
        with self._lock:
            steps = max(1, math.ceil(dt / self.SUBSTEP_S))
            h = dt / steps
            for _ in range(steps):
                self.torque = self._motor_torque()
                accel = (self.torque + self.load_torque - self.damping * self.velocity) / self.inertia
                self.velocity += accel * h
                self.position += self.velocity * h

    def handle(self, data: bytes) -> bytes:
        """Apply one frame addressed to this motor; return the reply payload."""
        with self._lock:
            self.frames_received += 1
            data = bytes(data)
            if data == ENTER_MOTOR_MODE:
                self.in_motor_mode, self.command = True, ZERO_TORQUE
            elif data == EXIT_MOTOR_MODE:
                self.in_motor_mode, self.command = False, ZERO_TORQUE
            elif data == SET_ZERO:
                self.zero_offset = self.position
            elif self.in_motor_mode:
                self.command = decode_command(data, self.limits)
            return self._reply()

    def _reply(self) -> bytes:
        full = self.reply_bytes == REPLY_FULL_BYTES
        reply = MitReply(
            motor_id=self.motor_id,
            position=self.reported_position,
            velocity=self.velocity,
            torque=self.torque,
            temperature_c=self.temperature_c if full else None,
            error_code=self.fault_code if full else None,
        )
        return encode_reply(reply, self.limits, self.temperature_offset_c)

    def serve(self, bus: can.BusABC) -> "SimulatedAK80":
        """Answer frames on bus in a background thread, integrating in wall-clock time."""
        if self._thread is not None:
            raise RuntimeError("simulated AK80 is already serving")
        self._stop.clear()
        self._thread = threading.Thread(target=self._serve, args=(bus,), name=f"sim-ak80-{self.motor_id}", daemon=True)
        self._thread.start()
        return self

    def _serve(self, bus: can.BusABC) -> None:
        last = time.monotonic()
        while not self._stop.is_set():
            message = bus.recv(timeout=0.02)
            now = time.monotonic()
            self.advance(now - last)
            last = now
            if message is None or message.is_extended_id or message.arbitration_id != self.motor_id:
                continue
            if len(message.data) != 8:
                continue  # the firmware ignores frames of other lengths
            reply = self.handle(message.data)
            bus.send(can.Message(arbitration_id=self.reply_id, data=reply, is_extended_id=False))

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
