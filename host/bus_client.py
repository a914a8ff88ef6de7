"""`BusClient`: the host's view of the lead MCU and, through it, the six local units. Transport only: it
speaks the protocol in its own units (motor commands per node and channel, millivolts, ticks); joint
angles, limits and pressure scales are the layers on top (`JointController`, `PressureScale`).

    with BusClient("/dev/ttyACM0") as bus:
        bus.send_motor_commands(JointController(config).position(angles).motors)
        snap = bus.next_snapshot(timeout=0.1)

- `connect()` (or entering the `with` block) opens the port and runs the HELLO handshake: the lead's
  schema hash and protocol version must equal this host's, otherwise `SchemaMismatch` names both hashes.
- Commands: JOINT_COMMANDS (per-motor `MotorCommand`s; every motor not named brakes),
  PRESSURE_SETPOINT (millivolts at the regulator's input), and the acknowledged requests ESTOP,
  CLEAR_ESTOP, SET_CONFIG and SET_NODE_CONFIG, which wait for the lead's ACK and raise on refusal.
- Packet spec: a lead of another spec fails the handshake (`SchemaMismatch` names both hashes and says to
  reflash); locals of another spec, which the lead does not poll, are listed by `node_spec_mismatches()`
  (node, hash, what to do), and `fault` holds why a re-handshake after a reconnect failed.
- Settings: HELLO_REPLY carries the lead's bus settings (`hello.config`, a protocol BusConfig) and every
  node's stored settings from its last PONG (`hello.nodes[k - 1].config`). `bus_config()` and
  `node_config(node)` read them back from the lead now; `set_config(cycle_period_us=2000)` and
  `set_node_config(node, address=6)` change only the fields named and keep the rest as the lead reports them.
- Readback: every BUS_SNAPSHOT is stamped with the host receive time and the lead's clock (unwrapped);
  `latest` is the newest, `next_snapshot()` pops a bounded queue that drops the oldest entry when a slow
  consumer lets it fill (`dropped_snapshots` counts them). BUS_STATS and LOG are kept the same way.
- Keep-alive: once the host has commanded motors, a service thread repeats the last command whenever
  nothing was sent for `keepalive_period`, so the lead's host watchdog trips only when this process
  dies or hangs its service thread, not while the user is idle. PWM pulses are repeated with the time
  they have left (then as brake), so a repeat never lengthens a pulse. ESTOP and CLEAR_ESTOP forget the
  last command, so clearing an e-stop never resumes what was moving before it.
- After a reconnect (USB unplug, simulator restart) the service thread redoes the handshake and forgets
  the last command: a rebooted lead has stopped the motors, and it stays so until the caller commands.
- Leaving the `with` block, normally or by an exception, brakes every motor and closes the port.
"""

from __future__ import annotations

import collections
import dataclasses
import enum
import random
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable, Iterable

import numpy as np

from panovine import protocol as wire
from panovine.errors import UserError
from panovine.host.serial_link import DEFAULT_BAUDRATE, LinkDown, LinkError, RawCallback, ReceivedPacket, SerialLink
from panovine.robot import NUM_LOCAL_UNITS

DUTY_PER_COUNT = wire.MotorCommand.SCALES["duty"]  # full scale per count of a duty field (the spec says)
MOTORS_PER_NODE = wire.SPEC.constants["motors_per_node"]
SPEC_MISMATCH_ADVICE = ("firmware and host were built from different packet specs — reflash the lead "
                        "(pio run -e lead_mcu -t upload) or update this host")

class MotorMode(str, enum.Enum):
    COAST = "coast"  # driver asleep: outputs float, the joint is free
    BRAKE = "brake"  # outputs shorted: the joint resists motion
    PWM_PULSE = "pwm_pulse"  # signed duty for pulse_ms, then brake (teleop rate control)
    POSITION = "position"  # the local closes the loop on its encoder to target_ticks, duty <= max_duty


NEVER_HEARD_US = 0xFFFFFFFF  # a snapshot's age_us of a node the lead has had no data from since it started


@dataclass(frozen=True)
class MotorCommand:
    node: int  # local unit address, 1..6
    channel: int  # 0 or 1
    mode: MotorMode
    duty: float = 0.0  # pwm_pulse: signed fraction of full scale, [-1, 1]
    pulse_ms: int = 0  # pwm_pulse: how long the duty is applied
    target_ticks: int = 0  # position: encoder target
    max_duty: float = 0.0  # position: cap for the local's loop output


_WIRE_MODE = {
    MotorMode.COAST: wire.MotorMode.coast,
    MotorMode.BRAKE: wire.MotorMode.brake,
    MotorMode.PWM_PULSE: wire.MotorMode.pwm_pulse,
    MotorMode.POSITION: wire.MotorMode.position,
}


class BusError(UserError):
    """The lead cannot be used as asked; the message is one line a user can act on."""


class HandshakeTimeout(BusError):
    """Nothing answered HELLO in time."""


class NotALead(HandshakeTimeout):
    """Bytes arrive, but no PanoVine frames: another kind of device, or another baud rate."""


class SchemaMismatch(BusError):
    """The lead firmware was built from another packet spec."""


class AckError(BusError):
    """The lead refused a request, or did not acknowledge it in time."""


class BusTimeout(BusError):
    """An expected message (snapshot, stats) did not arrive in time."""


@dataclass(frozen=True)
class Timed:
    """A lead->host message with the host time it arrived (time.monotonic())."""

    host_time: float
    message: Any


@dataclass(frozen=True)
class TimedSnapshot:
    host_time: float  # time.monotonic() at reception
    lead_time: float  # s on the lead's clock, unwrapped across the 32-bit microsecond wrap
    snapshot: Any  # protocol BusSnapshot

    def ticks(self) -> np.ndarray:
        """(6, 2) encoder ticks indexed [node - 1, channel]."""
        return np.array([n.encoder_ticks for n in self.snapshot.nodes], dtype=np.int64)

    def present(self) -> list[bool]:
        return [bool(n.present) for n in self.snapshot.nodes]


class _LeadClock:
    """Unwraps the lead's 32-bit microsecond clock (it wraps every 71.6 minutes)."""

    def __init__(self) -> None:
        self._last: int | None = None
        self._wraps = 0

    def seconds(self, raw_us: int) -> float:
        if self._last is not None and raw_us < self._last and self._last - raw_us > 1 << 31:
            self._wraps += 1
        self._last = raw_us
        return (raw_us + (self._wraps << 32)) * 1e-6


def firmware_text(version: Any) -> str:
    return f"{version.major}.{version.minor}.{version.patch}" if hasattr(version, "major") else ".".join(map(str, version))


@dataclass(frozen=True)
class NodeSpecMismatch:
    """A local whose PONG carried another packet spec's schema hash: the lead does not poll it."""

    node: int
    schema_hash: int
    firmware: str

    def message(self) -> str:
        return (f"node {self.node} (firmware {self.firmware}) runs packet spec 0x{self.schema_hash:08X}, this host "
                f"0x{wire.SCHEMA_HASH:08X}: the lead does not poll it; reflash it "
                f"(pio run -e teensy_local -t upload; it keeps its stored address)")


def node_spec_mismatches(hello: Any) -> list[NodeSpecMismatch]:
    """The nodes a HELLO_REPLY lists as answering with another schema hash."""
    return [NodeSpecMismatch(node, info.schema_hash, firmware_text(info.firmware))
            for node, info in enumerate(hello.nodes, start=1)
            if info.present and info.schema_hash != wire.SCHEMA_HASH]


def enabled_nodes(config: Any) -> list[int]:
    """The node addresses a BusConfig's enabled_mask polls."""
    return [n for n in range(1, NUM_LOCAL_UNITS + 1) if config.enabled_mask >> (n - 1) & 1]


def bus_config_text(config: Any) -> str:
    """A BusConfig in one line for people."""
    period = "as fast as the wire allows" if not config.cycle_period_us else f"every {config.cycle_period_us} us"
    stats = f"every {config.stats_period_ms} ms" if config.stats_period_ms else "on request"
    nodes = ",".join(map(str, enabled_nodes(config))) or "none"
    return (f"{config.bus_baud / 1e6:g} Mbaud, cycle {period}, slot timeout {config.slot_timeout_us} us, "
            f"node command timeout {config.node_command_timeout_ms} ms, host timeout {config.host_timeout_ms} ms, "
            f"stats {stats}, re-probe every {config.reprobe_period_ms} ms, nodes {nodes}")


def with_changes(record: Any, changes: dict[str, Any]) -> Any:
    """A copy of a protocol record with `changes` applied; ValueError naming an unknown field."""
    names = [f.name for f in dataclasses.fields(record)]
    unknown = sorted(set(changes) - set(names))
    if unknown:
        raise ValueError(f"{type(record).__name__} has no field {', '.join(unknown)} (fields: {', '.join(names)})")
    return dataclasses.replace(record, **changes)


def _duty_units(fraction: float, what: str) -> int:
    if not -1.0 <= fraction <= 1.0:
        raise ValueError(f"{what} must be within [-1, 1] of full scale, got {fraction}")
    return int(round(fraction / DUTY_PER_COUNT))


def wire_joint_commands(motors: Iterable[MotorCommand], default: MotorMode = MotorMode.BRAKE) -> Any:
    """Per-motor host commands -> one protocol JointCommands; channels not named get `default`."""
    nodes = [wire.NodeMotors(motor=[wire.MotorCommand(mode=_WIRE_MODE[default]) for _ in range(MOTORS_PER_NODE)])
             for _ in range(NUM_LOCAL_UNITS)]
    seen: set[tuple[int, int]] = set()
    for m in motors:
        if not 1 <= m.node <= NUM_LOCAL_UNITS or not 0 <= m.channel < MOTORS_PER_NODE:
            raise ValueError(f"no motor node {m.node} channel {m.channel} (nodes 1..{NUM_LOCAL_UNITS}, channels 0..{MOTORS_PER_NODE - 1})")
        if (m.node, m.channel) in seen:
            raise ValueError(f"node {m.node} channel {m.channel} is commanded twice")
        seen.add((m.node, m.channel))
        nodes[m.node - 1].motor[m.channel] = wire.MotorCommand(
            mode=_WIRE_MODE[m.mode],
            duty=_duty_units(m.duty, "duty"),
            pulse_ms=m.pulse_ms,
            target_ticks=m.target_ticks,
            max_duty=abs(_duty_units(m.max_duty, "max_duty")),
        )
    return wire.JointCommands(nodes=nodes)


def _remaining_pulses(command: Any, elapsed_ms: float) -> Any:
    """`command` as it should be repeated `elapsed_ms` after it was first sent: each PWM pulse with the
    time it has left, or braking once it is over."""
    nodes = []
    for node in command.nodes:
        motors = []
        for m in node.motor:
            if m.mode == wire.MotorMode.pwm_pulse:
                left = int(m.pulse_ms - elapsed_ms)
                m = wire.MotorCommand(mode=wire.MotorMode.pwm_pulse, duty=m.duty, pulse_ms=left) if left > 0 \
                    else wire.MotorCommand(mode=wire.MotorMode.brake)
            motors.append(m)
        nodes.append(wire.NodeMotors(motor=motors))
    return wire.JointCommands(nodes=nodes)


class BusClient:
    def __init__(
        self,
        port: str,
        *,
        baudrate: int = DEFAULT_BAUDRATE,
        handshake_timeout: float = 1.0,
        queue_size: int = 256,
        keepalive_period: float = 0.1,
        on_raw: RawCallback | None = None,
    ):
        self.port = port
        self.handshake_timeout = handshake_timeout
        self.keepalive_period = keepalive_period
        self.link = SerialLink(port, baudrate=baudrate, on_packet=self._on_packet, on_raw=on_raw, on_state=self._on_state)
        self.hello: Any = None  # the last HELLO_REPLY
        self._cond = threading.Condition()  # guards everything below; notified on every message
        self._snapshots: collections.deque[TimedSnapshot] = collections.deque(maxlen=queue_size)
        self._latest: TimedSnapshot | None = None
        self._snapshot_count = 0
        self._dropped = 0
        self._stats: Timed | None = None
        self._logs: collections.deque[Timed] = collections.deque(maxlen=100)
        self._acks: collections.deque[Timed] = collections.deque(maxlen=64)
        self._hello_replies: collections.deque[Timed] = collections.deque(maxlen=8)
        self._foreign_hello_replies = 0  # HELLO_REPLYs with another schema hash or protocol version
        self._lead_clock = _LeadClock()
        self._reconnected = False
        self._fault: BusError | None = None  # set when a re-handshake after reconnect fails
        # One command at a time: a keep-alive must never repeat an older command after a newer one.
        self._command_lock = threading.Lock()
        self._last_command: tuple[float, Any] | None = None  # (host time first sent, protocol JointCommands)
        self._last_command_sent = 0.0  # host time of the latest JOINT_COMMANDS, keep-alives included
        self._closing = threading.Event()
        self._service: threading.Thread | None = None

    # --- lifecycle ----------------------------------------------------------------------------------

    def connect(self) -> Any:
        """Open the port and handshake; returns the HELLO_REPLY. Raises LinkError or BusError."""
        self.link.open()
        try:
            self.handshake()
        except BaseException:
            self.link.close()
            raise
        with self._cond:  # what arrived before the reply was sent before the HELLO: stale
            self._snapshots.clear()
            self._dropped = 0
        self._service = threading.Thread(target=self._service_loop, name=f"bus-client {self.port}", daemon=True)
        self._service.start()
        return self.hello

    def close(self) -> None:
        self._closing.set()
        if self._service is not None:
            self._service.join(timeout=2.0)
        self.link.close()

    def __enter__(self) -> "BusClient":
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        try:
            if self.link.connected:
                self.stop_motors()
        except (LinkError, BusError):
            pass  # the device is gone: the lead's host watchdog stops the motors
        finally:
            self.close()

    # --- handshake ----------------------------------------------------------------------------------

    def handshake(self, timeout: float | None = None) -> Any:
        """HELLO until a reply with our nonce arrives; checks protocol version and schema hash."""
        timeout = self.handshake_timeout if timeout is None else timeout
        nonce = random.getrandbits(32)
        start = time.monotonic()
        deadline = start + timeout
        reply: Timed | None = None
        while reply is None and time.monotonic() < deadline:
            try:
                self.link.send(wire.Hello(nonce=nonce))
            except LinkDown:
                self.link.wait_connected(min(0.1, max(0.0, deadline - time.monotonic())))
                continue
            resend_at = min(deadline, time.monotonic() + 0.2)  # the first HELLO may meet a lead still booting
            with self._cond:
                reply = self._wait_locked(lambda: self._hello_after(start, nonce), resend_at)
        if reply is None:
            raise self._no_answer(timeout)
        message = reply.message
        if isinstance(message, wire.ForeignHelloReply) or message.schema_hash != wire.SCHEMA_HASH \
                or message.protocol_version != wire.PROTOCOL_VERSION:
            raise SchemaMismatch(
                f"{self.port}: lead firmware {firmware_text(message.firmware)} has packet spec "
                f"0x{message.schema_hash:08X} (protocol v{message.protocol_version}), this host has "
                f"0x{wire.SCHEMA_HASH:08X} (protocol v{wire.PROTOCOL_VERSION}): {SPEC_MISMATCH_ADVICE}"
            )
        self.hello = message
        return message

    def _hello_after(self, start: float, nonce: int) -> Timed | None:
        for item in reversed(self._hello_replies):
            if item.host_time < start:
                break
            if isinstance(item.message, wire.ForeignHelloReply) or item.message.nonce == nonce:
                return item
        return None

    def _no_answer(self, timeout: float) -> BusError:
        stats = self.link.decoder_stats
        received = self.link.bytes_received
        if received and not stats.frames_ok:
            return NotALead(f"{self.port} sends data but no PanoVine frames ({received} bytes, {stats.rejected} bad frames): "
                            "it is not a PanoVine lead, or it runs at another baud rate")
        if received:
            return HandshakeTimeout(f"the lead at {self.port} sends frames but did not answer HELLO within {timeout:g} s")
        return HandshakeTimeout(f"no answer from {self.port} within {timeout:g} s: is the PanoVine lead powered "
                                "and running its firmware?")

    # --- reception (reader thread) ------------------------------------------------------------------

    def _on_packet(self, received: ReceivedPacket) -> None:
        message = received.message
        with self._cond:
            if isinstance(message, wire.BusSnapshot):
                item = TimedSnapshot(received.host_time, self._lead_clock.seconds(message.lead_time_us), message)
                if len(self._snapshots) == self._snapshots.maxlen:
                    self._dropped += 1
                self._snapshots.append(item)
                self._latest = item
                self._snapshot_count += 1
            elif isinstance(message, wire.BusStats):
                self._stats = Timed(received.host_time, message)
            elif isinstance(message, wire.Ack):
                self._acks.append(Timed(received.host_time, message))
            elif isinstance(message, wire.Log):
                self._logs.append(Timed(received.host_time, message))
            elif isinstance(message, (wire.HelloReply, wire.ForeignHelloReply)):
                self._hello_replies.append(Timed(received.host_time, message))
                if isinstance(message, wire.ForeignHelloReply) or message.schema_hash != wire.SCHEMA_HASH:
                    self._foreign_hello_replies += 1
            self._cond.notify_all()

    def _on_state(self, connected: bool) -> None:
        with self._cond:
            if connected and self.link.connections > 1:
                self._reconnected = True
                self._lead_clock = _LeadClock()
            self._cond.notify_all()
        if connected and self.link.connections > 1:
            self._forget_command()  # a rebooted lead has stopped the motors: they stay stopped

    def _wait_locked(self, found: Callable[[], Any], deadline: float) -> Any:
        """Wait (holding self._cond) until found() returns something, or the deadline passes."""
        while True:
            value = found()
            remaining = deadline - time.monotonic()
            if value is not None or remaining <= 0:
                return value
            self._cond.wait(remaining)

    # --- readback -----------------------------------------------------------------------------------

    @property
    def latest(self) -> TimedSnapshot | None:
        return self._latest

    @property
    def snapshot_count(self) -> int:
        """Snapshots received since connect (including any dropped from the queue)."""
        return self._snapshot_count

    @property
    def dropped_snapshots(self) -> int:
        """Snapshots pushed out of the queue unread by a consumer slower than the bus."""
        return self._dropped

    @property
    def latest_stats(self) -> Timed | None:
        return self._stats

    @property
    def foreign_hello_replies(self) -> int:
        """HELLO_REPLYs received from firmware of another packet spec (each handshake that met one)."""
        return self._foreign_hello_replies

    @property
    def fault(self) -> BusError | None:
        """Why the lead cannot be used since a reconnect (its re-handshake failed, e.g. another packet spec)."""
        return self._fault

    def node_spec_mismatches(self) -> list[NodeSpecMismatch]:
        """The locals that answer with another packet spec, as the last handshake saw them."""
        return node_spec_mismatches(self.hello) if self.hello is not None else []

    def logs(self) -> list[Timed]:
        with self._cond:
            return list(self._logs)

    def next_snapshot(self, timeout: float = 0.5) -> TimedSnapshot:
        """Pop the oldest queued snapshot, waiting up to `timeout`; BusTimeout if none came."""
        with self._cond:
            if self._wait_locked(lambda: self._snapshots or None, time.monotonic() + timeout) is None:
                raise BusTimeout(f"no BUS_SNAPSHOT from {self.port} within {timeout:g} s")
            return self._snapshots.popleft()

    def drain_snapshots(self) -> list[TimedSnapshot]:
        """Every queued snapshot, oldest first; empties the queue."""
        with self._cond:
            items = list(self._snapshots)
            self._snapshots.clear()
            return items

    def wait_for_snapshot(self, predicate: Callable[[TimedSnapshot], bool], timeout: float) -> TimedSnapshot:
        """Consume queued snapshots until one satisfies `predicate`; BusTimeout after `timeout`."""
        deadline = time.monotonic() + timeout
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise BusTimeout(f"no matching BUS_SNAPSHOT from {self.port} within {timeout:g} s")
            try:
                item = self.next_snapshot(remaining)
            except BusTimeout:
                continue
            if predicate(item):
                return item

    def request_stats(self, timeout: float = 0.5) -> Timed:
        """GET_STATS, then the first BUS_STATS that arrives after it."""
        start = time.monotonic()
        self._send(wire.GetStats())
        with self._cond:
            found = self._wait_locked(lambda: self._stats if self._stats and self._stats.host_time >= start else None,
                                      start + timeout)
        if found is None:
            raise BusTimeout(f"no BUS_STATS from {self.port} within {timeout:g} s of GET_STATS")
        return found

    # --- commands -----------------------------------------------------------------------------------

    def send_motor_commands(self, motors: Iterable[MotorCommand]) -> None:
        """One JOINT_COMMANDS with these per-motor commands; every motor not named brakes."""
        command = wire_joint_commands(motors)
        with self._command_lock:
            self._send_command(command)
            self._last_command = (self._last_command_sent, command)

    def stop_motors(self) -> None:
        """Brake every motor (and keep them braked through the keep-alive)."""
        self.send_motor_commands(())

    def send_pressure_setpoint(self, millivolts: int) -> None:
        """The pressure regulator's command input, mV (`PressureScale.setpoint(kpa).millivolts`)."""
        self._send(wire.PressureSetpoint(setpoint_mv=millivolts))

    def estop(self, timeout: float = 0.5) -> Any:
        """Latch the lead's e-stop. The last command is forgotten, so clearing never resumes it."""
        self._forget_command()
        return self._request(wire.Estop(), timeout)

    def clear_estop(self, timeout: float = 0.5) -> Any:
        """Release the e-stop; nothing moves until the next command (the lead cleared its own too)."""
        self._forget_command()
        return self._request(wire.ClearEstop(), timeout)

    def _forget_command(self) -> None:
        with self._command_lock:
            self._last_command = None

    def bus_config(self) -> Any:
        """The bus settings the lead runs on now (a protocol BusConfig), read back with a HELLO."""
        return self.handshake().config

    def node_config(self, node: int) -> Any:
        """The stored settings (a protocol NodeConfigData) of the node at address `node`, as its last PONG
        told the lead; BusError if no node answers there."""
        if node not in wire.LOCAL_ADDRESSES:
            raise ValueError(f"no node address {node} (nodes {wire.LOCAL_ADDRESSES.start}..{wire.LOCAL_ADDRESSES.stop - 1})")
        info = self.handshake().nodes[node - 1]
        if not info.present:
            raise BusError(f"no node answers at address {node} on {self.port}")
        return info.config

    def set_config(self, config: Any = None, *, timeout: float = 0.5, **changes: Any) -> Any:
        """SET_CONFIG, acknowledged by the lead; returns the BusConfig sent. `config` (a protocol BusConfig)
        is the base, else the lead's current settings; keyword arguments change single fields of it:
        `bus.set_config(cycle_period_us=2000)` keeps every other setting as it is."""
        new = with_changes(self.bus_config() if config is None else config, changes)
        self._request(wire.SetConfig(config=new), timeout)
        return new

    def set_node_config(self, node: int, config: Any = None, *, timeout: float = 2.0, **changes: Any) -> Any:
        """SET_NODE_CONFIG: store settings in the node now at address `node`; returns the NodeConfigData sent.
        `config` is the base, else the node's current settings; keyword arguments change single fields:
        `bus.set_node_config(3, address=6)` moves node 3 to 6 and keeps its other settings.
        The lead acknowledges once the node answers at its (new) address."""
        new = with_changes(self.node_config(node) if config is None else config, changes)
        self._request(wire.SetNodeConfig(node=node, config=new), timeout)
        return new

    def _request(self, message: Any, timeout: float) -> Any:
        start = time.monotonic()
        sequence = self._send(message)
        type_id = type(message).TYPE_ID

        def ack() -> Any:
            for item in self._acks:
                a = item.message
                if item.host_time >= start and a.acked_type == type_id and a.acked_sequence == sequence:
                    return a
            return None

        with self._cond:
            answer = self._wait_locked(ack, start + timeout)
        if answer is None:
            raise AckError(f"the lead did not acknowledge {type(message).NAME} within {timeout:g} s")
        if answer.result != wire.AckResult.ok:
            result = answer.result.name if isinstance(answer.result, wire.AckResult) else f"result {answer.result}"
            raise AckError(f"the lead refused {type(message).NAME}: {result}")
        return answer

    def _send(self, message: Any) -> int:
        if self._fault is not None:
            raise self._fault
        return self.link.send(message)

    def _send_command(self, command: Any) -> None:
        """JOINT_COMMANDS: the message that feeds the lead's host watchdog."""
        self._send(command)
        self._last_command_sent = time.monotonic()

    # --- service thread: re-handshake and keep-alive ------------------------------------------------

    def _service_loop(self) -> None:
        while not self._closing.wait(self.keepalive_period / 2):
            with self._cond:
                reconnected, self._reconnected = self._reconnected, False
            try:
                if reconnected:
                    self.handshake()
                    self._fault = None
                else:
                    self._keep_alive()
            except SchemaMismatch as err:
                self._fault = err  # every later call says why
            except (LinkError, BusError):
                if reconnected:
                    with self._cond:
                        self._reconnected = True  # not answering yet (still booting): try again

    def _keep_alive(self) -> None:
        with self._command_lock:
            if self._last_command is None or time.monotonic() - self._last_command_sent < self.keepalive_period:
                return
            sent_at, command = self._last_command
            self._send_command(_remaining_pulses(command, (time.monotonic() - sent_at) * 1000))
