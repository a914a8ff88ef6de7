"""Build and load the native firmware simulation (firmware/native) and drive it through its C API."""

from __future__ import annotations

import ctypes
import dataclasses
import fcntl
import hashlib
import os
import shutil
import subprocess
import threading
from pathlib import Path
from typing import Iterator

from panovine.errors import UserError

REPO_ROOT = Path(__file__).resolve().parents[2]
FIRMWARE_DIR = REPO_ROOT / "firmware"
NATIVE_DIR = FIRMWARE_DIR / "native"
DEFAULT_PROTOCOL_INCLUDE = FIRMWARE_DIR / "lib" / "panovine_protocol"
LIBRARY_NAME = "libpv_sim.so"

PAIRS = {"forward": 0, "return": 1}


class NativeBuildError(UserError, RuntimeError):
    """cmake is missing or the firmware did not compile; the message ends with the compiler's output."""


def default_build_dir(protocol_include: Path | None = None) -> Path:
    """build/firmware-native for the project's own protocol header; a directory per other header."""
    if protocol_include is None or Path(protocol_include).resolve() == DEFAULT_PROTOCOL_INCLUDE.resolve():
        return REPO_ROOT / "build" / "firmware-native"
    digest = hashlib.sha1(str(Path(protocol_include).resolve()).encode()).hexdigest()[:10]
    return REPO_ROOT / "build" / f"firmware-native-{digest}"


_built: dict[tuple[str, tuple[str, ...]], Path] = {}
_built_lock = threading.Lock()


def build_native(
    protocol_include: str | os.PathLike | None = None,
    *,
    build_dir: str | os.PathLike | None = None,
    targets: tuple[str, ...] = ("pv_sim",),
) -> Path:
    """Configure and build the native firmware with CMake (once per process; make rebuilds only what changed).

    `protocol_include` is a directory holding another `panovine_protocol.h` (e.g. generated from a different
    spec with `panovine protocol generate --spec S --root R`: R/firmware/lib/panovine_protocol): the
    simulated firmware then speaks that spec and reports its schema hash. The firmware must still compile
    against it, so change only what the firmware does not name (add a message, a field at the end...).
    `targets`: "pv_sim" (the shared library) and/or the unit-test programs ("test_encoder", ...).
    Returns the build directory. Concurrent callers (parallel test processes) wait for each other."""
    include = Path(protocol_include).resolve() if protocol_include is not None else DEFAULT_PROTOCOL_INCLUDE
    if not (include / "panovine_protocol.h").is_file():
        raise NativeBuildError(f"{include} holds no panovine_protocol.h")
    out = Path(build_dir).resolve() if build_dir is not None else default_build_dir(include)
    key = (str(out), tuple(sorted(targets)))
    with _built_lock:
        if key in _built:
            return _built[key]
        if shutil.which("cmake") is None:
            raise NativeBuildError("cmake not found: install it (Debian: apt-get install cmake build-essential)")
        out.mkdir(parents=True, exist_ok=True)
        with open(out / ".build.lock", "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            if not _configured_for(out, include):  # (cmake --build re-runs cmake itself when CMakeLists change)
                _run(["cmake", "-S", str(NATIVE_DIR), "-B", str(out), "-DCMAKE_BUILD_TYPE=Release",
                      f"-DPANOVINE_PROTOCOL_INCLUDE={include}"], "configuring")
            _run(["cmake", "--build", str(out), "--parallel", "2", "--target", *targets], "building")
        _built[key] = out
        return out


def _configured_for(build_dir: Path, include: Path) -> bool:
    cache = build_dir / "CMakeCache.txt"
    return cache.is_file() and f"PANOVINE_PROTOCOL_INCLUDE:PATH={include}\n" in cache.read_text(errors="replace")


def _run(cmd: list[str], what: str) -> None:
    proc = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    if proc.returncode != 0:
        tail = "\n".join(proc.stdout.splitlines()[-40:])
        raise NativeBuildError(f"{what} the native firmware failed ({' '.join(cmd[:2])} ...):\n{tail}")


# ---- C structures (mirror firmware/native/pv_sim.h) ---------------------------------------------------------

class _Config(ctypes.Structure):
    _fields_ = [
        ("num_nodes", ctypes.c_uint32),
        ("turnaround_ns", ctypes.c_uint32),
        ("driver_release_ns", ctypes.c_uint32),
        ("boot_ns", ctypes.c_uint32),
        ("watchdog_ns", ctypes.c_uint32),
        ("host_queue_bytes", ctypes.c_uint32),
        ("seed", ctypes.c_uint64),
        ("encoder_noise_counts", ctypes.c_double),
        ("builtin_plant", ctypes.c_int32),
        ("flash_program_ns", ctypes.c_uint32),
        ("flash_erase_ns", ctypes.c_uint32),
    ]


class _MotorOutput(ctypes.Structure):
    _fields_ = [("asleep", ctypes.c_int32), ("reverse", ctypes.c_int32), ("duty", ctypes.c_uint32)]


class _BusStats(ctypes.Structure):
    _fields_ = [(name, ctypes.c_uint64) for name in (
        "forward_bytes", "return_bytes", "forward_corrupted", "forward_dropped", "return_corrupted",
        "return_dropped", "collisions", "collided_bytes")] + [
        ("max_drivers", ctypes.c_uint32), ("reserved", ctypes.c_uint32)] + [
        (name, ctypes.c_uint64) for name in ("reports_accepted", "corrupted_reports_accepted", "cycles",
                                             "complete_cycles")]


class _NodeInfo(ctypes.Structure):
    _fields_ = [
        ("powered", ctypes.c_int32), ("running", ctypes.c_int32), ("address", ctypes.c_uint32),
        ("status", ctypes.c_uint32), ("reset_cause", ctypes.c_uint32), ("boots", ctypes.c_uint32),
        ("baud", ctypes.c_uint32), ("reports_sent", ctypes.c_uint32),
        ("encoder_ticks", ctypes.c_int32 * 2), ("encoder_raw", ctypes.c_uint32 * 2),
        ("applied_duty", ctypes.c_int32 * 2),
    ] + [(name, ctypes.c_uint32) for name in (
        "rx_ok", "crc_errors", "framing_errors", "overruns", "seq_gaps", "command_timeouts", "schema_mismatches")] + [
        ("shaft_angle", ctypes.c_double * 2), ("storage_busy_ns", ctypes.c_uint64), ("storage_erases", ctypes.c_uint32),
        ("reserved", ctypes.c_uint32)]


@dataclasses.dataclass(frozen=True)
class MotorOutput:
    """What a DRV8838 channel is driven with: asleep = coast; awake with duty 0 = brake."""

    asleep: bool
    reverse: bool
    duty: float  # 0..1

    @property
    def signed_duty(self) -> float:
        return 0.0 if self.asleep else (-self.duty if self.reverse else self.duty)

    @property
    def stopped(self) -> bool:
        return self.asleep or self.duty == 0


@dataclasses.dataclass(frozen=True)
class BusStats:
    """Wire-level counters of the simulated bus and what the lead made of them (see pv_sim.h)."""

    forward_bytes: int
    return_bytes: int
    forward_corrupted: int
    forward_dropped: int
    return_corrupted: int
    return_dropped: int
    collisions: int
    collided_bytes: int
    max_drivers: int
    reports_accepted: int
    corrupted_reports_accepted: int
    cycles: int
    complete_cycles: int


@dataclasses.dataclass(frozen=True)
class NodeInfo:
    """One simulated local unit as its firmware sees itself now."""

    powered: bool
    running: bool
    address: int
    status: int  # NodeStatus bits
    reset_cause: int  # ResetCause value of the current boot
    boots: int
    baud: int
    reports_sent: int
    encoder_ticks: tuple[int, int]
    encoder_raw: tuple[int, int]
    applied_duty: tuple[int, int]
    counters: dict[str, int]
    shaft_angle: tuple[float, float]  # built-in plant, rad
    storage_busy_s: float  # time spent writing the EEPROM emulation since the simulation started
    storage_erases: int  # flash sector erases of the EEPROM emulation


def _declare(lib: ctypes.CDLL) -> ctypes.CDLL:
    P, u32, i32, u64, dbl, sz = ctypes.c_void_p, ctypes.c_uint32, ctypes.c_int32, ctypes.c_uint64, ctypes.c_double, ctypes.c_size_t
    sigs = {
        "pv_sim_default_config": (None, [ctypes.POINTER(_Config)]),
        "pv_sim_create": (P, [ctypes.POINTER(_Config)]),
        "pv_sim_destroy": (None, [P]),
        "pv_sim_schema_hash": (u32, []),
        "pv_sim_advance": (None, [P, u64]),
        "pv_sim_now_ns": (u64, [P]),
        "pv_sim_lead_clock_ns": (u64, [P]),
        "pv_sim_host_write": (sz, [P, ctypes.c_char_p, sz]),
        "pv_sim_host_read": (sz, [P, ctypes.c_char_p, sz]),
        "pv_sim_host_pending": (sz, [P]),
        "pv_sim_motor_output": (ctypes.c_int, [P, u32, u32, ctypes.POINTER(_MotorOutput)]),
        "pv_sim_set_encoder_volts": (ctypes.c_int, [P, u32, u32, dbl]),
        "pv_sim_set_builtin_plant": (ctypes.c_int, [P, u32, i32]),
        "pv_sim_set_imu_quaternion": (ctypes.c_int, [P, u32, dbl, dbl, dbl, dbl]),
        "pv_sim_set_pressure_feedback_volts": (ctypes.c_int, [P, dbl]),
        "pv_sim_pressure_setpoint_volts": (dbl, [P]),
        "pv_sim_set_byte_error_rate": (ctypes.c_int, [P, i32, dbl]),
        "pv_sim_set_drop_rate": (ctypes.c_int, [P, i32, dbl]),
        "pv_sim_set_power": (ctypes.c_int, [P, u32, i32]),
        "pv_sim_set_mute": (ctypes.c_int, [P, u32, i32]),
        "pv_sim_set_stuck_driver": (ctypes.c_int, [P, u32, i32]),
        "pv_sim_set_hang": (ctypes.c_int, [P, u32, i32]),
        "pv_sim_set_imu_present": (ctypes.c_int, [P, u32, i32]),
        "pv_sim_set_de_float": (ctypes.c_int, [P, u32, u64]),
        "pv_sim_fill_flash": (ctypes.c_int, [P, u32]),
        "pv_sim_bus_stats": (None, [P, ctypes.POINTER(_BusStats)]),
        "pv_sim_node_info": (ctypes.c_int, [P, u32, ctypes.POINTER(_NodeInfo)]),
    }
    for name, (restype, argtypes) in sigs.items():
        fn = getattr(lib, name)
        fn.restype, fn.argtypes = restype, argtypes
    return lib


def load_library(protocol_include: str | os.PathLike | None = None) -> ctypes.CDLL:
    """The simulation's shared library, built first if needed."""
    return _declare(ctypes.CDLL(str(build_native(protocol_include) / LIBRARY_NAME)))


class SimBus:
    """One lead and `nodes` locals on a simulated RS-485 bus, in virtual time (nothing runs between calls).

    Units are numbered 1..nodes; unit k boots with bus address k. Times are in seconds of virtual time.
    Use as a context manager, or call close()."""

    def __init__(
        self,
        nodes: int = 6,
        *,
        seed: int = 1,
        turnaround_s: float = 2e-6,
        driver_release_s: float = 1e-6,
        boot_s: float = 0.3,
        watchdog_s: float = 0.5,
        encoder_noise_counts: float = 1.0,
        builtin_plant: bool = True,
        host_queue_bytes: int = 4 << 20,
        flash_program_s: float | None = None,
        flash_erase_s: float | None = None,
        protocol_include: str | os.PathLike | None = None,
    ):
        self._sim = None
        if not 1 <= nodes <= 6:
            raise ValueError(f"nodes = {nodes}: the bus has 1 to 6 locals")
        self._lib = load_library(protocol_include)
        cfg = _Config()
        self._lib.pv_sim_default_config(ctypes.byref(cfg))
        cfg.num_nodes = nodes
        cfg.turnaround_ns = round(turnaround_s * 1e9)
        cfg.driver_release_ns = round(driver_release_s * 1e9)
        cfg.boot_ns = round(boot_s * 1e9)
        cfg.watchdog_ns = round(watchdog_s * 1e9)
        cfg.host_queue_bytes = host_queue_bytes
        cfg.seed = seed
        cfg.encoder_noise_counts = encoder_noise_counts
        cfg.builtin_plant = int(builtin_plant)
        if flash_program_s is not None:  # default: the flash's typical times (pv_sim_default_config)
            cfg.flash_program_ns = round(flash_program_s * 1e9)
        if flash_erase_s is not None:
            cfg.flash_erase_ns = round(flash_erase_s * 1e9)
        self._sim = self._lib.pv_sim_create(ctypes.byref(cfg))
        if not self._sim:
            raise RuntimeError("pv_sim_create failed")
        self.nodes = nodes
        self._read_buffer = ctypes.create_string_buffer(1 << 16)

    # lifecycle
    def close(self) -> None:
        if getattr(self, "_sim", None):
            self._lib.pv_sim_destroy(self._sim)
            self._sim = None

    def __enter__(self) -> "SimBus":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        self.close()

    @property
    def schema_hash(self) -> int:
        return self._lib.pv_sim_schema_hash()

    # time
    def advance(self, seconds: float) -> None:
        self._lib.pv_sim_advance(self._sim, round(seconds * 1e9))

    @property
    def now(self) -> float:
        return self._lib.pv_sim_now_ns(self._sim) / 1e9

    @property
    def lead_clock(self) -> float:
        """The lead's clock now, s: what its snapshots' `lead_time_us` count (unwrapped), so that a host
        reading can be placed on the simulation's time line (it starts just before the 32-bit wrap)."""
        return self._lib.pv_sim_lead_clock_ns(self._sim) / 1e9

    # the lead's USB serial
    def host_write(self, data: bytes) -> int:
        return self._lib.pv_sim_host_write(self._sim, data, len(data))

    def host_read(self) -> bytes:
        """Everything the lead has sent to the host since the last call."""
        chunks = []
        while True:
            n = self._lib.pv_sim_host_read(self._sim, self._read_buffer, len(self._read_buffer))
            if n == 0:
                return b"".join(chunks)
            chunks.append(self._read_buffer.raw[:n])

    # plant hooks
    def _check(self, rc: int, what: str) -> None:
        if rc != 0:
            raise ValueError(f"{what}: unit 1..{self.nodes}, channel 0..1, pair 'forward'/'return', rate 0..1")

    def motor_output(self, unit: int, channel: int) -> MotorOutput:
        out = _MotorOutput()
        self._check(self._lib.pv_sim_motor_output(self._sim, unit, channel, ctypes.byref(out)), "motor_output")
        return MotorOutput(bool(out.asleep), bool(out.reverse), out.duty / 10000.0)

    def motor_outputs(self) -> Iterator[tuple[int, int, MotorOutput]]:
        for unit in range(1, self.nodes + 1):
            for channel in (0, 1):
                yield unit, channel, self.motor_output(unit, channel)

    def set_encoder_volts(self, unit: int, channel: int, volts: float) -> None:
        """Set the analog encoder voltage (0..3.3 V is one turn); turns that unit's built-in plant off."""
        self._check(self._lib.pv_sim_set_encoder_volts(self._sim, unit, channel, volts), "set_encoder_volts")

    def set_builtin_plant(self, unit: int, enabled: bool) -> None:
        self._check(self._lib.pv_sim_set_builtin_plant(self._sim, unit, int(enabled)), "set_builtin_plant")

    def set_imu_quaternion(self, unit: int, w: float, x: float, y: float, z: float) -> None:
        self._check(self._lib.pv_sim_set_imu_quaternion(self._sim, unit, w, x, y, z), "set_imu_quaternion")

    def set_pressure_feedback_volts(self, volts: float) -> None:
        self._lib.pv_sim_set_pressure_feedback_volts(self._sim, volts)

    @property
    def pressure_setpoint_volts(self) -> float:
        return self._lib.pv_sim_pressure_setpoint_volts(self._sim)

    # faults
    def set_byte_error_rate(self, pair: str, rate: float) -> None:
        """Probability that a byte on `pair` ('forward' or 'return') arrives with a flipped bit."""
        self._check(self._lib.pv_sim_set_byte_error_rate(self._sim, PAIRS.get(pair, -1), rate), "set_byte_error_rate")

    def set_drop_rate(self, pair: str, rate: float) -> None:
        """Probability that a byte on `pair` is lost (a UART framing error discards it)."""
        self._check(self._lib.pv_sim_set_drop_rate(self._sim, PAIRS.get(pair, -1), rate), "set_drop_rate")

    def set_power(self, unit: int, on: bool) -> None:
        self._check(self._lib.pv_sim_set_power(self._sim, unit, int(on)), "set_power")

    def set_mute(self, unit: int, mute: bool) -> None:
        """The unit keeps running but never drives the return pair (a dead transceiver)."""
        self._check(self._lib.pv_sim_set_mute(self._sim, unit, int(mute)), "set_mute")

    def set_stuck_driver(self, unit: int, stuck: bool) -> None:
        """The unit's RS-485 driver stays enabled: every other reply collides with it."""
        self._check(self._lib.pv_sim_set_stuck_driver(self._sim, unit, int(stuck)), "set_stuck_driver")

    def set_hang(self, unit: int, hang: bool) -> None:
        """The unit's firmware stops running; its watchdog resets it after the watchdog timeout."""
        self._check(self._lib.pv_sim_set_hang(self._sim, unit, int(hang)), "set_hang")

    def set_de_float(self, unit: int, seconds: float) -> None:
        """After each reset while powered, the unit's RS-485 DE floats high for `seconds` (no pull-down, firmware
        not yet driving it low), so its transceiver drives the return pair meanwhile. 0: low from reset."""
        self._check(self._lib.pv_sim_set_de_float(self._sim, unit, round(seconds * 1e9)), "set_de_float")

    def fill_flash(self, unit: int) -> None:
        """The worst case of the unit's EEPROM emulation: every byte holds data and every sector's log is full,
        so the next changed byte of each sector erases it and programs its 72 bytes back."""
        self._check(self._lib.pv_sim_fill_flash(self._sim, unit), "fill_flash")

    def set_imu_present(self, unit: int, present: bool) -> None:
        self._check(self._lib.pv_sim_set_imu_present(self._sim, unit, int(present)), "set_imu_present")

    # counters
    def bus_stats(self) -> BusStats:
        s = _BusStats()
        self._lib.pv_sim_bus_stats(self._sim, ctypes.byref(s))
        return BusStats(**{f.name: getattr(s, f.name) for f in dataclasses.fields(BusStats)})

    def node_info(self, unit: int) -> NodeInfo:
        n = _NodeInfo()
        self._check(self._lib.pv_sim_node_info(self._sim, unit, ctypes.byref(n)), "node_info")
        counters = {name: getattr(n, name) for name in (
            "rx_ok", "crc_errors", "framing_errors", "overruns", "seq_gaps", "command_timeouts", "schema_mismatches")}
        return NodeInfo(
            powered=bool(n.powered), running=bool(n.running), address=n.address, status=n.status,
            reset_cause=n.reset_cause, boots=n.boots, baud=n.baud, reports_sent=n.reports_sent,
            encoder_ticks=tuple(n.encoder_ticks), encoder_raw=tuple(n.encoder_raw),
            applied_duty=tuple(n.applied_duty), counters=counters, shaft_angle=tuple(n.shaft_angle),
            storage_busy_s=n.storage_busy_ns / 1e9, storage_erases=n.storage_erases)
