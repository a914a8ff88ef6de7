"""Robot configuration: typed dataclasses loaded from one YAML file per physical robot.

What lives here is what differs between two robots built from the same design: which local node and
motor channel drives each joint, the calibration tables, limits, the pressure regulator's scale, the
cameras' USB paths and the spool motor's CAN settings. Geometry shared by every robot of the design is
the robot model (`panovine/robot_model.yaml`), which this file only points to.

Units in YAML are the ones people measure in (degrees, kPa, m, ms) and say so in the key name; the
dataclasses hold SI units (rad, rad/s, m, s) except where the name says otherwise. The file is read by
the project's one YAML reader (`panovine.config_file`): every error names the file, line and key path,
e.g. `robot.yaml:31: joints[3].encoder_to_degrees: ticks must be strictly increasing (...)`, and
`RobotConfig.load(path, collect=True)` reports every problem of a file at once (one per line).
Joint tables use the project's one joint-table schema (`panovine.calibration`); `RobotConfig.calibration`
is the typed `Calibration` every reader of the encoders goes through.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can

import panovine
from panovine.calibration import Calibration, CalibrationError, LookupTable, joint_table_mapping, read_joint_table
from panovine.config_file import Document, Fields, describe, read_yaml
from panovine.host.ak80 import MitLimits
from panovine.robot import NUM_CAMERAS, NUM_JOINTS, NUM_LOCAL_UNITS

EXAMPLE_CONFIG = Path(__file__).with_name("configs") / "example_robot.yaml"
CAMERA_PATH_PREFIX = "/dev/v4l/by-path/"
CAN_BITRATES = (10_000, 20_000, 50_000, 100_000, 125_000, 250_000, 500_000, 800_000, 1_000_000)


@dataclass(frozen=True)
class MotorChannel:
    """One DRV8838 output of a local unit and the encoder read next to it.

    sign: this motor's encoder ticks = sign * the joint table's ticks; positive duty moves this motor's
    ticks up (wire motor and encoder so that holds, as the local's position loop assumes)."""

    node: int  # local unit address, 1..6
    channel: int  # 0 or 1
    sign: int  # +1 or -1


@dataclass(frozen=True)
class JointConfig:
    name: str
    primary: MotorChannel
    antagonist: MotorChannel  # the second motor/encoder of the antagonistic pair
    encoder_to_angle: LookupTable  # primary-frame ticks -> rad (the config's part of `RobotConfig.calibration`)
    min_angle: float  # rad
    max_angle: float  # rad
    max_rate: float  # rad/s, teleop rate limit
    rate_at_full_duty: float  # rad/s the joint moves at duty 1 (teleop rate -> duty gain)
    max_duty: float  # in (0, 1]: cap for PWM pulses and the local's position loop

    @property
    def motors(self) -> tuple[MotorChannel, MotorChannel]:
        return (self.primary, self.antagonist)


@dataclass(frozen=True)
class JointControlConfig:
    pulse_ms: int  # teleop PWM pulse length; longer than the command period so pulses overlap


@dataclass(frozen=True)
class GrowthConfig:
    max_speed: float  # m/s of deployed length, both directions
    max_length: float  # m


@dataclass(frozen=True)
class CanConfig:
    interface: str  # python-can interface: socketcan, gs_usb, slcan, virtual, ...
    channel: str
    bitrate: int


@dataclass(frozen=True)
class SpoolConfig:
    can: CanConfig
    motor_id: int  # the AK80-9's CAN id (commands go to it)
    reply_id: int  # the id the motor replies to (its "master" id; 0 by default)
    limits: MitLimits
    reply_temperature_offset_c: int  # temperature byte = deg C + offset
    radius: float  # m, effective spool radius
    gear_ratio: float  # motor output revolutions per spool revolution
    payout_direction: int  # +1 if positive motor rotation pays material out
    payout_per_length: float  # m of spool payout per m of deployed length (eversion: about 2)
    velocity_kd: float  # N·m·s/rad, damping gain of the MIT velocity mode used for growth
    watchdog_timeout: float  # s without a host command before torque off + exit motor mode
    reply_timeout: float  # s to wait for the motor's reply to enter motor mode
    odometer_to_length: LookupTable  # odometer (rad of payout-direction motor rotation) -> deployed m

    def motor_velocity_for_growth(self, growth_m_s: float) -> float:
        """Motor rad/s (signed, motor frame) that deploys the body at growth_m_s."""
        return self.payout_direction * growth_m_s * self.payout_per_length / self.radius * self.gear_ratio


@dataclass(frozen=True)
class CountScale:
    """An MCU peripheral's counts at its full scale, and the regulator-side volts that corresponds to."""

    full_scale_counts: int
    full_scale_volts: float


@dataclass(frozen=True)
class PressureConfig:
    command_volts_to_kpa: LookupTable  # regulator's analog command input
    monitor_volts_to_kpa: LookupTable  # regulator's analog monitor output
    setpoint_pwm: CountScale  # lead PWM (filtered, amplified) driving the command input
    feedback_adc: CountScale  # lead ADC reading the monitor output
    max_kpa: float
    default_kpa: float
    step_kpa: float  # one joystick X/A press


@dataclass(frozen=True)
class CameraConfig:
    index: int  # 0 nearest the base .. 18
    name: str
    path: str  # /dev/v4l/by-path/...: identical webcams have no serial numbers


@dataclass(frozen=True)
class RobotConfig:
    name: str
    joints: tuple[JointConfig, ...]
    joint_control: JointControlConfig
    growth: GrowthConfig
    spool: SpoolConfig
    pressure: PressureConfig
    cameras: tuple[CameraConfig, ...]
    robot_model: Path | None  # None: the model shipped with panovine
    source: Path | None = None  # the file this was loaded from

    @property
    def robot_model_path(self) -> Path:
        return self.robot_model or Path(panovine.__file__).with_name("robot_model.yaml")

    @property
    def calibration(self) -> Calibration:
        """The joint tables with each joint's encoder signs, and the spool's odometer -> length table."""
        return Calibration(tuple(j.encoder_to_angle for j in self.joints),
                           tuple((j.primary.sign, j.antagonist.sign) for j in self.joints),
                           self.spool.odometer_to_length)

    @classmethod
    def load(cls, path: str | Path, *, collect: bool = False) -> "RobotConfig":
        """The config in `path`; `collect=True` reports every problem of the file (ConfigErrors)."""
        path = Path(path)
        document = read_yaml(path, collect=collect)
        return _parse_robot(document, path.resolve().parent, path)

    @classmethod
    def from_mapping(cls, data: Any, base_dir: Path | None = None, source: Path | None = None) -> "RobotConfig":
        """From plain data (what `to_mapping` gives); errors start with the key path."""
        return _parse_robot(Document(data), base_dir or Path.cwd(), source)

    def to_mapping(self) -> dict:
        """YAML-ready data that `from_mapping` reads back to an equal config (recorders store it)."""
        return {
            "name": self.name,
            "robot_model": None if self.robot_model is None else str(self.robot_model),
            "joints": [_joint_mapping(j) for j in self.joints],
            "joint_control": {"pulse_ms": self.joint_control.pulse_ms},
            "growth": {"max_speed_m_s": self.growth.max_speed, "max_length_m": self.growth.max_length},
            "spool": _spool_mapping(self.spool),
            "pressure": _pressure_mapping(self.pressure),
            "cameras": [{"index": c.index, "name": c.name, "path": c.path} for c in self.cameras],
        }


def load_example() -> RobotConfig:
    """The shipped example robot (the authors' calibration tables)."""
    return RobotConfig.load(EXAMPLE_CONFIG)


def _finished(section: Fields, value):
    section.finish()
    return value


def _table(s: Fields, name: str) -> LookupTable:
    """A {x: [...], y: [...]} lookup table (volts -> kPa, odometer -> m)."""
    try:
        return LookupTable.from_mapping(s.raw(name), name=s.key(name))
    except CalibrationError as err:
        raise s.error(name, str(err).removeprefix(f"{s.key(name)}: ")) from None


# --- sections --------------------------------------------------------------------------------------


def _parse_robot(document: Document, base_dir: Path, source: Path | None) -> RobotConfig:
    """Each top-level section, joint and camera is read as an independent item (so a collecting document
    reports the problems of all of them); the checks across sections run once every part has read well."""
    root = document.fields(what="robot config")
    root.raw("templates", None)  # free space for YAML anchors; merged where they are referenced
    parts: dict[str, Any] = {}

    def part(name: str, parse) -> None:
        with document.item():
            parts[name] = parse()

    part("name", lambda: root.text("name"))
    part("robot_model", lambda: _parse_model_path(root, base_dir))
    part("joints", lambda: tuple(document.each(root.sub_items("joints"), _parse_joint)))
    with document.item():
        _check_joint_names_unique(root)
    part("joint_control", lambda: _parse_joint_control(root.sub("joint_control")))
    part("growth", lambda: _parse_growth(root.sub("growth")))
    part("spool", lambda: _parse_spool(root.sub("spool")))
    part("pressure", lambda: _parse_pressure(root.sub("pressure")))
    part("cameras", lambda: _parse_cameras(root))
    root.finish()
    document.close()
    joints = parts["joints"]
    if len(joints) != NUM_JOINTS:
        raise root.error("joints", f"expected {NUM_JOINTS} joints (three orthogonal pairs), got {len(joints)}")
    _check_motor_channels_unique(root, joints)
    _check_growth_against_spool(root, parts["growth"], parts["spool"])
    return RobotConfig(**parts, source=source)


def _parse_model_path(root: Fields, base_dir: Path) -> Path | None:
    model = root.raw("robot_model", None)
    if model is None:
        return None
    if not isinstance(model, str) or not model.strip():
        raise root.error("robot_model", f"expected a file path or null, got {describe(model)}")
    path = (base_dir / model).resolve()
    if not path.is_file():
        raise root.error("robot_model", f"file not found: {path}")
    return path


def _parse_motor(s: Fields) -> MotorChannel:
    return _finished(s, MotorChannel(
        node=s.integer("node", minimum=1, maximum=NUM_LOCAL_UNITS),
        channel=s.integer("channel", choices=(0, 1)),
        sign=s.integer("sign", choices=(1, -1)),
    ))


def _parse_joint(s: Fields) -> JointConfig:
    table = read_joint_table(s, "encoder_to_degrees")
    low_deg, high_deg = (math.degrees(v) for v in table.y_range)
    limits = s.sub("limits_deg")
    min_deg, max_deg = limits.number("min"), limits.number("max")
    limits.finish()
    for key, value in (("min", min_deg), ("max", max_deg)):
        if not low_deg - 1e-9 <= value <= high_deg + 1e-9:
            raise limits.error(key, f"{value:g} deg is outside the range of encoder_to_degrees "
                                    f"({low_deg:g}..{high_deg:g} deg): the angle could not be measured there")
    if min_deg >= max_deg:
        raise limits.error(None, f"min ({min_deg:g}) must be below max ({max_deg:g})")
    max_rate = s.number("max_rate_deg_s", above=0)
    full_duty_rate = s.number("rate_at_full_duty_deg_s", above=0)
    max_duty = s.number("max_duty", above=0, maximum=1)
    if max_rate > full_duty_rate * max_duty + 1e-9:
        raise s.error("max_rate_deg_s", f"{max_rate:g} deg/s is more than max_duty ({max_duty:g}) x "
                                        f"rate_at_full_duty_deg_s ({full_duty_rate:g}) can give")
    return _finished(s, JointConfig(
        name=s.text("name"),
        primary=_parse_motor(s.sub("primary")),
        antagonist=_parse_motor(s.sub("antagonist")),
        encoder_to_angle=table,
        min_angle=math.radians(min_deg),
        max_angle=math.radians(max_deg),
        max_rate=math.radians(max_rate),
        rate_at_full_duty=math.radians(full_duty_rate),
        max_duty=max_duty,
    ))


def _check_joint_names_unique(root: Fields) -> None:
    """Joints are named in logs, limit messages and recordings: a second joint of one name is reported
    (each repetition, at its line), not silently shadowed."""
    first: dict[str, int] = {}
    for i, joint in enumerate(root.sub_items("joints")):
        name = joint.data.get("name")
        if not isinstance(name, str):
            continue  # the joint's own parse reports that
        if name in first:
            root.document.report(joint.error("name", f"{name!r} is already the name of joints[{first[name]}]"))
        else:
            first[name] = i


def _check_motor_channels_unique(root: Fields, joints: tuple[JointConfig, ...]) -> None:
    owner: dict[tuple[int, int], str] = {}
    for i, (joint, fields) in enumerate(zip(joints, root.sub_items("joints"))):
        for role, motor in (("primary", joint.primary), ("antagonist", joint.antagonist)):
            here = f"joints[{i}].{role}"
            first = owner.setdefault((motor.node, motor.channel), here)
            if first != here:
                raise fields.error(role, f"node {motor.node} channel {motor.channel} is already used by {first}")


def _parse_joint_control(s: Fields) -> JointControlConfig:
    return _finished(s, JointControlConfig(pulse_ms=s.integer("pulse_ms", minimum=1, maximum=10_000)))


def _parse_growth(s: Fields) -> GrowthConfig:
    return _finished(s, GrowthConfig(max_speed=s.number("max_speed_m_s", above=0), max_length=s.number("max_length_m", above=0)))


def _parse_can(s: Fields) -> CanConfig:
    return _finished(s, CanConfig(
        interface=s.text("interface", choices=frozenset(can.VALID_INTERFACES)),
        channel=str(s.raw("channel")),
        bitrate=s.integer("bitrate", choices=CAN_BITRATES),
    ))


def _parse_mit_limits(s: Fields) -> MitLimits:
    defaults = MitLimits()
    return _finished(s, MitLimits(
        position_rad=s.number("position_rad", defaults.position_rad, above=0),
        velocity_rad_s=s.number("velocity_rad_s", defaults.velocity_rad_s, above=0),
        torque_nm=s.number("torque_nm", defaults.torque_nm, above=0),
        kp_max=s.number("kp_max", defaults.kp_max, above=0),
        kd_max=s.number("kd_max", defaults.kd_max, above=0),
    ))


def _parse_spool(s: Fields) -> SpoolConfig:
    limits = _parse_mit_limits(s.sub("mit_limits"))
    velocity_kd = s.number("velocity_kd", above=0)
    if velocity_kd > limits.kd_max:
        raise s.error("velocity_kd", f"{velocity_kd:g} exceeds mit_limits.kd_max ({limits.kd_max:g})")
    table = _table(s, "odometer_to_length_m")
    if not table.increasing:
        raise s.error("odometer_to_length_m", "deployed length must grow with the odometer")
    return _finished(s, SpoolConfig(
        can=_parse_can(s.sub("can")),
        motor_id=s.integer("motor_id", minimum=1, maximum=0x7FF),
        reply_id=s.integer("reply_id", 0, minimum=0, maximum=0x7FF),
        limits=limits,
        reply_temperature_offset_c=s.integer("reply_temperature_offset_c", 40, minimum=0, maximum=255),
        radius=s.number("radius_m", above=0),
        gear_ratio=s.number("gear_ratio", 1.0, above=0),
        payout_direction=s.integer("payout_direction", 1, choices=(1, -1)),
        payout_per_length=s.number("payout_per_length", 2.0, above=0),
        velocity_kd=velocity_kd,
        watchdog_timeout=s.number("watchdog_timeout_ms", above=0) / 1000,
        reply_timeout=s.number("reply_timeout_ms", 500, above=0) / 1000,
        odometer_to_length=table,
    ))


def _check_growth_against_spool(root: Fields, growth: GrowthConfig, spool: SpoolConfig) -> None:
    fields = root.sub("growth")
    needed = abs(spool.motor_velocity_for_growth(growth.max_speed))
    if needed > spool.limits.velocity_rad_s:
        raise fields.error("max_speed_m_s",
                           f"{growth.max_speed:g} m/s needs {needed:.1f} rad/s at the spool motor, "
                           f"above spool.mit_limits.velocity_rad_s ({spool.limits.velocity_rad_s:g})")
    table_max = spool.odometer_to_length.y_range[1]
    if growth.max_length > table_max + 1e-9:
        raise fields.error("max_length_m", f"{growth.max_length:g} m is beyond the spool.odometer_to_length_m table "
                                           f"(which ends at {table_max:g} m)")


def _parse_count_scale(s: Fields) -> CountScale:
    return _finished(s, CountScale(
        full_scale_counts=s.integer("full_scale_counts", minimum=1, maximum=1 << 24),
        full_scale_volts=s.number("full_scale_volts", above=0),
    ))


def _parse_pressure(s: Fields) -> PressureConfig:
    command = _table(s, "command_volts_to_kpa")
    monitor = _table(s, "monitor_volts_to_kpa")
    for name, table in (("command_volts_to_kpa", command), ("monitor_volts_to_kpa", monitor)):
        if not table.increasing:
            raise s.error(name, "pressure must rise with voltage")
    pwm = _parse_count_scale(s.sub("setpoint_pwm"))
    adc = _parse_count_scale(s.sub("feedback_adc"))
    max_kpa = s.number("max_kpa", above=0)
    if not command.y[0] <= max_kpa <= command.y[-1]:
        raise s.error("max_kpa", f"{max_kpa:g} kPa is outside command_volts_to_kpa ({command.y[0]:g}..{command.y[-1]:g} kPa)")
    volts_at_max = command.inverse(max_kpa)
    if volts_at_max > pwm.full_scale_volts + 1e-9:
        raise s.error("max_kpa", f"{max_kpa:g} kPa needs {volts_at_max:.2f} V but setpoint_pwm reaches only "
            f"{pwm.full_scale_volts:g} V"
        )
    if monitor.inverse(max_kpa) > adc.full_scale_volts + 1e-9:
        raise s.error("feedback_adc", f"full_scale_volts {adc.full_scale_volts:g} V cannot read max_kpa ({max_kpa:g} kPa)")
    return _finished(s, PressureConfig(
        command_volts_to_kpa=command,
        monitor_volts_to_kpa=monitor,
        setpoint_pwm=pwm,
        feedback_adc=adc,
        max_kpa=max_kpa,
        default_kpa=s.number("default_kpa", minimum=command.y[0], maximum=max_kpa),
        step_kpa=s.number("step_kpa", above=0, maximum=max_kpa),
    ))


def _parse_cameras(root: Fields) -> tuple[CameraConfig, ...]:
    seen: dict[tuple[str, Any], str] = {}

    def camera(s: Fields) -> CameraConfig:
        parsed = _finished(s, CameraConfig(
            index=s.integer("index", minimum=0, maximum=NUM_CAMERAS - 1),
            name=s.text("name"),
            path=s.text("path"),
        ))
        if not parsed.path.startswith(CAMERA_PATH_PREFIX):
            raise s.error("path", f"must start with {CAMERA_PATH_PREFIX} (identical webcams have no serial numbers "
                                  f"and /dev/videoN changes between boots), got {parsed.path!r}")
        for field in ("index", "name", "path"):
            value = getattr(parsed, field)
            first = seen.setdefault((field, value), s.path)
            if first != s.path:
                raise s.error(field, f"{value!r} is already used by {first}")
        return parsed

    cameras = root.document.each(root.sub_items("cameras"), camera)
    return tuple(sorted(cameras, key=lambda c: c.index))


# --- back to YAML data -----------------------------------------------------------------------------


def _motor_mapping(m: MotorChannel) -> dict:
    return {"node": m.node, "channel": m.channel, "sign": m.sign}


def _joint_mapping(j: JointConfig) -> dict:
    return {
        "name": j.name,
        "primary": _motor_mapping(j.primary),
        "antagonist": _motor_mapping(j.antagonist),
        "encoder_to_degrees": joint_table_mapping(j.encoder_to_angle),
        "limits_deg": {"min": math.degrees(j.min_angle), "max": math.degrees(j.max_angle)},
        "max_rate_deg_s": math.degrees(j.max_rate),
        "rate_at_full_duty_deg_s": math.degrees(j.rate_at_full_duty),
        "max_duty": j.max_duty,
    }


def _spool_mapping(s: SpoolConfig) -> dict:
    lim = s.limits
    return {
        "can": {"interface": s.can.interface, "channel": s.can.channel, "bitrate": s.can.bitrate},
        "motor_id": s.motor_id,
        "reply_id": s.reply_id,
        "mit_limits": {"position_rad": lim.position_rad, "velocity_rad_s": lim.velocity_rad_s, "torque_nm": lim.torque_nm,
                       "kp_max": lim.kp_max, "kd_max": lim.kd_max},
        "reply_temperature_offset_c": s.reply_temperature_offset_c,
        "radius_m": s.radius,
        "gear_ratio": s.gear_ratio,
        "payout_direction": s.payout_direction,
        "payout_per_length": s.payout_per_length,
        "velocity_kd": s.velocity_kd,
        "watchdog_timeout_ms": s.watchdog_timeout * 1000,
        "reply_timeout_ms": s.reply_timeout * 1000,
        "odometer_to_length_m": s.odometer_to_length.to_mapping(),
    }


def _pressure_mapping(p: PressureConfig) -> dict:
    def counts(c: CountScale) -> dict:
        return {"full_scale_counts": c.full_scale_counts, "full_scale_volts": c.full_scale_volts}

    return {
        "command_volts_to_kpa": p.command_volts_to_kpa.to_mapping(),
        "monitor_volts_to_kpa": p.monitor_volts_to_kpa.to_mapping(),
        "setpoint_pwm": counts(p.setpoint_pwm),
        "feedback_adc": counts(p.feedback_adc),
        "max_kpa": p.max_kpa,
        "default_kpa": p.default_kpa,
        "step_kpa": p.step_kpa,
    }
