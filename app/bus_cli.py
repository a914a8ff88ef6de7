"""`panovine bus`: diagnose the robot bus through the lead's USB serial port (or `panovine firmware-sim`'s pty).

    panovine bus scan    --port P                       which nodes answer, firmware, reset causes
    panovine bus monitor --port P [--duration S]        live table of every node
    panovine bus jog     --port P --node N --motor M --duty D --ms T
    panovine bus stats   --port P [--duration S]        counters, cycle rate, latency histogram
    panovine bus capture --port P FILE [--duration S]   raw bytes with timestamps
    panovine bus decode  FILE                           a capture as a table of frames
    panovine bus set-address --port P --node OLD --to NEW

Every command prints for people by default and one JSON object with --json (monitor: one per refresh).
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import dataclasses
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from panovine import protocol as wire
from panovine.app.arguments import CommandError, UsageError, note, number, number_arg, output_arg, positive_number, \
    whole_number
from panovine.host.bus_client import NEVER_HEARD_US, BusClient, BusError, MotorCommand, MotorMode, TimedSnapshot, \
    bus_config_text, enabled_nodes, firmware_text, node_spec_mismatches
from panovine.host.capture import FRAME_TABLE_HEADER, CaptureError, CaptureWriter, decode_capture, frame_line, frame_record
from panovine.host.config import EXAMPLE_CONFIG, RobotConfig
from panovine.host.joint_control import JointController, MotorRange
from panovine.host.pressure import PressureScale
from panovine.host.serial_link import LinkError, SerialLink
from panovine.outputs import staged

PORT_ENV = "PANOVINE_PORT"
NODES = range(1, wire.SPEC.constants["num_locals"] + 1)
MOTORS = range(wire.SPEC.constants["motors_per_node"])
# The node settings set-address may change besides the address (the rest of NodeConfigData, from the spec).
NODE_SETTINGS = [f for f in wire.SPEC.records["NodeConfigData"].fields if f.name != "address"]
# Every lead-level counter of BUS_STATS (the per-node ones are its "nodes").
LEAD_COUNTERS = [f.name for f in wire.SPEC.messages["BUS_STATS"].fields if f.name not in ("nodes", "cycles", "cycle_overruns")]
# Latency histogram bin edges, ms over the fastest snapshot of the window.
LATENCY_EDGES_MS = (0.0, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, math.inf)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.description = (
        "Diagnose the robot bus through the lead's USB serial port. Against the simulation, run "
        "`panovine firmware-sim --nodes 6 --link /tmp/panovine-lead` in another terminal and pass "
        "--port /tmp/panovine-lead (or set PANOVINE_PORT)."
    )
    actions = parser.add_subparsers(metavar="ACTION")

    def action(name: str, help_: str, description: str, *, port: bool = True) -> argparse.ArgumentParser:
        p = actions.add_parser(name, help=help_, description=description)
        if port:
            p.add_argument("--port", default=os.environ.get(PORT_ENV),
                           help=f"the lead's serial port, e.g. /dev/ttyACM0 or firmware-sim's --link path (default: ${PORT_ENV})")
            p.add_argument("--timeout", type=positive_number, default=1.0, help="seconds to wait for the lead to answer HELLO (default 1)")
        p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
        return p

    p = action("scan", "handshake, then show the bus settings and which nodes answer, with their firmware and settings",
               "Handshake with the lead; print its firmware, packet spec hash and bus settings, and for every "
               "address 1-6 whether a node answers, its firmware version, why it last reset and its stored settings.")
    p.set_defaults(func=run_scan)

    p = action("monitor", "live table of every node: encoders, angles, IMU, status, data age, cycle rate",
               "Live table of every node (encoder ticks and calibrated angle, IMU quaternion, applied duty, "
               "status flags, data age) and the bus cycle rate, updated in place. A node whose data is older "
               f"than {STALE_CYCLES} bus cycles is marked stale (its last values greyed), a silent or lost link "
               "is said in the title and as a line when it goes and comes back; with --json each change is an "
               "event object. Exit status 1 when the lead sent nothing for --give-up seconds, or at the end of "
               "--duration. Ctrl-C ends it.")
    _config_argument(p)
    _until_argument(p)
    p.add_argument("--refresh", type=positive_number, default=10.0, help="table updates per second (default 10)")
    p.add_argument("--give-up", type=number_arg(minimum=0), default=DEFAULT_GIVE_UP_S, metavar="S",
                   help=f"exit with status 1 after S seconds without data from the lead (default {DEFAULT_GIVE_UP_S:g}; "
                        "0: keep waiting)")
    p.set_defaults(func=run_monitor)

    p = action("jog", "drive one motor for one PWM pulse (or to an encoder target), within its joint's limits",
               "Drive one motor with one PWM pulse (--duty, --ms), or in position mode to an encoder target "
               "(--to), every other motor braking; wait for it to end, and print how far that motor's encoder "
               "moved. The motor stays within its joint's limits of the robot config (in that encoder's ticks, "
               "inside the joint's calibration table): a target outside them is refused, a pulse is refused "
               "at a limit and braked when the encoder reaches one. --ignore-limits drives past them.")
    p.add_argument("--node", type=int, required=True, choices=NODES, metavar="N", help="node address, 1-6")
    p.add_argument("--motor", type=int, required=True, choices=MOTORS, metavar="M", help="motor channel, 0 or 1")
    p.add_argument("--duty", type=duty_arg, help="signed duty, a fraction of full scale in [-1, 1] (with --to: the "
                                                 "loop's duty cap, default the joint's max_duty)")
    p.add_argument("--ms", type=pulse_ms_arg, help="pulse length in ms (1-60000); with --to: how long the loop may "
                                                   "take (default 2000)")
    p.add_argument("--to", type=whole_number, metavar="TICKS", help="position mode: the encoder target, in ticks")
    p.add_argument("--settle", type=positive_number, default=0.1, help="seconds to wait after the pulse before reading (default 0.1)")
    _config_argument(p)
    p.add_argument("--ignore-limits", action="store_true",
                   help="drive past the joint's limits and calibration table (deliberately: nothing stops it there)")
    p.set_defaults(func=run_jog)

    p = action("stats", "per-node counters, cycle rate and snapshot latency over a time window",
               "Watch the bus for a while: cycle rate, snapshots lost on the link, every node's counters "
               "(lead's view and the node's own) over the window, and a histogram of snapshot latency. "
               "Lead and host clocks are not synchronised, so latency is measured over the fastest snapshot "
               "of the window (its jitter and queueing, not the fixed transport delay).")
    p.add_argument("--duration", type=positive_number, default=2.0, help="seconds to watch (default 2)")
    p.set_defaults(func=run_stats)

    p = action("capture", "record the raw bytes of the link, both directions, with timestamps",
               "Record every byte the lead sends (and the one HELLO this command sends) with host timestamps, "
               "for `panovine bus decode`. Ctrl-C ends it. An existing FILE is kept unless --force; nothing "
               "received within --timeout is an error and writes nothing; a port that disappears ends the "
               "capture with status 1 (what came before is kept).")
    p.add_argument("file", type=Path, help="capture file to write (appears when the capture ends)")
    p.add_argument("--force", action="store_true", help="replace FILE if it exists")
    _until_argument(p)
    p.set_defaults(func=run_capture)

    p = action("decode", "decode a capture offline into a table of frames (corrupt frames shown as such)",
               "Decode a capture file into one line per frame: time, direction, route, type, sequence and "
               "content; frames that fail a check are shown as CORRUPT with the check they failed.", port=False)
    p.add_argument("file", type=Path, help="capture file written by `panovine bus capture`")
    p.set_defaults(func=run_decode)

    p = action("set-address", "store a new bus address in a local node",
               "Store a new address in the local node that answers at --node. Its other stored settings (read "
               "back from the lead, as `scan` shows them) stay as they are unless given here.")
    p.add_argument("--node", type=int, required=True, choices=NODES, metavar="OLD", help="the node's current address")
    p.add_argument("--to", type=int, required=True, choices=NODES, metavar="NEW", help="the address to store")
    for f in NODE_SETTINGS:
        unit = f" [{f.unit}]" if f.unit else ""
        p.add_argument(f"--{f.name.replace('_', '-')}", dest=f.name, type=number if f.type_name == "f32" else whole_number,
                       help=f"{f.doc}{unit} (default: keep the node's current value)")
    p.set_defaults(func=run_set_address)


# --- argument types --------------------------------------------------------------------------------

duty_arg = number_arg(minimum=-1, maximum=1)  # a signed fraction of full scale
pulse_ms_arg = number_arg(whole=True, minimum=1, maximum=60000)


def _until_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--duration", type=positive_number, help="stop after this many seconds (default: until Ctrl-C)")


def _config_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=Path, default=EXAMPLE_CONFIG,
                   help="robot config for calibrated angles and pressure (default: the example robot)")


def _load_config(path: Path) -> RobotConfig:
    return RobotConfig.load(path, collect=True)  # every problem of the file, as `panovine config check`


# --- sessions ----------------------------------------------------------------------------------------


@contextlib.contextmanager
def _bus(args: argparse.Namespace, **kwargs: Any) -> Iterator[BusClient]:
    """A connected BusClient; every link or bus failure becomes one CommandError line."""
    port = _port(args)
    try:
        with BusClient(port, handshake_timeout=args.timeout, **kwargs) as bus:
            yield bus
    except (LinkError, BusError) as err:
        raise CommandError(str(err)) from None


def _port(args: argparse.Namespace) -> str:
    if not args.port:
        raise UsageError(f"no port: pass --port (e.g. /dev/ttyACM0, or the --link path of `panovine firmware-sim`) "
                           f"or set {PORT_ENV}")
    return args.port


def _emit(args: argparse.Namespace, data: dict, text: str) -> None:
    print(json.dumps(data) if args.json else text, flush=True)


def _enum_name(value: Any) -> str:
    return value.name if hasattr(value, "name") and value.name else str(int(value))


def _counters_text(counters: dict[str, int]) -> str:
    return ", ".join(f"{name.replace('_', ' ')} {value}" for name, value in counters.items())


def _flag_names(value: Any, cls: type) -> list[str]:
    return [member.name for member in cls if member & value]


def _first_snapshot(bus: BusClient, timeout: float) -> TimedSnapshot:
    try:
        return bus.next_snapshot(timeout)
    except BusError:
        raise CommandError(f"the lead at {bus.port} answers HELLO but sends no BUS_SNAPSHOT within {timeout:g} s") from None


# --- scan ---------------------------------------------------------------------------------------------


def run_scan(args: argparse.Namespace) -> int:
    with _bus(args) as bus:
        hello = bus.hello
        enabled = enabled_nodes(hello.config)
        deadline = time.monotonic() + 0.3  # a lead that just booted may still be probing: keep asking a while
        while sum(info.present for info in hello.nodes) < len(enabled) and time.monotonic() < deadline:
            time.sleep(0.1)
            hello = bus.handshake()
    mismatches = node_spec_mismatches(hello)
    foreign = {m.node for m in mismatches}
    nodes = [{
        "address": address,
        "present": bool(info.present),
        "enabled": address in enabled,
        "firmware": firmware_text(info.firmware) if info.present else None,
        "reset_cause": _enum_name(info.reset_cause) if info.present else None,
        "schema_hash": info.schema_hash if info.present else None,
        "spec_mismatch": address in foreign,
        "config": dataclasses.asdict(info.config) if info.present else None,
    } for address, info in zip(NODES, hello.nodes)]
    lead = {
        "firmware": firmware_text(hello.firmware),
        "schema_hash": hello.schema_hash,
        "protocol_version": hello.protocol_version,
        "reset_cause": _enum_name(hello.reset_cause),
        "config": dataclasses.asdict(hello.config),
    }
    lines = [
        f"lead on {args.port}: firmware {lead['firmware']}, packet spec 0x{hello.schema_hash:08X} "
        f"(protocol v{hello.protocol_version}), reset cause {lead['reset_cause']}",
        f"bus: {bus_config_text(hello.config)}",
        f"{'node':>4}  {'answers':<8} {'firmware':<9} {'reset cause':<12} {'cmd t/o ms':>10} {'deadband':>8} "
        f"{'gain':>9} {'stall ms':>8} {'jump lim':>8}",
    ]
    for n in nodes:
        answers = "SPEC" if n["spec_mismatch"] else "yes" if n["present"] else ("no" if n["enabled"] else "disabled")
        line = f"{n['address']:>4}  {answers:<8} {n['firmware'] or '-':<9} {n['reset_cause'] or '-':<12}"
        if (c := n["config"]) is not None:
            line += (f" {c['command_timeout_ms']:>10} {c['position_deadband_ticks']:>8} {c['position_gain']:>9.3g} "
                     f"{c['stall_timeout_ms']:>8} {c['encoder_jump_limit']:>8}")
        lines.append(line)
    present = sum(n["present"] for n in nodes)
    lines.append(f"{present} of {len(nodes)} nodes answer" + (f", {len(mismatches)} with another packet spec" if mismatches else ""))
    lines += [m.message() for m in mismatches]
    _emit(args, {"port": args.port, "lead": lead, "nodes": nodes, "spec_mismatches": [m.message() for m in mismatches]},
          "\n".join(lines))
    return 0


# --- monitor ------------------------------------------------------------------------------------------


class _Readings:
    """What the robot config makes of a snapshot: each encoder's angle (through the config's calibration,
    for the joint whose motor (node, channel) carries it) and the regulator's pressure."""

    def __init__(self, config: RobotConfig):
        self.joints = JointController(config)
        self.pressure = PressureScale(config.pressure)
        self._encoder_of = {(m.node, m.channel): (j, k) for j, joint in enumerate(config.joints)
                            for k, m in enumerate(joint.motors)}

    def encoder_degrees(self, item: TimedSnapshot) -> dict[tuple[int, int], float]:
        angles = self.joints.calibration.encoder_angles(self.joints.encoder_vector(item.ticks()))
        return {motor: math.degrees(angles[j, k]) for motor, (j, k) in self._encoder_of.items()}

    def pressure_kpa(self, item: TimedSnapshot) -> float:
        return self.pressure.monitor_kpa(item.snapshot.pressure_feedback_mv / 1000)


def cycle_rate(first: TimedSnapshot, last: TimedSnapshot) -> float:
    """Bus cycles per second of the lead's own clock: true however the host link buffers or bursts."""
    span = last.lead_time - first.lead_time
    return (last.snapshot.cycle - first.snapshot.cycle) / span if span > 0 else 0.0


class _RateMeter:
    """Bus cycle rate over the last `window` seconds of lead time."""

    def __init__(self, window: float = 1.0):
        self.window = window
        self._items: collections.deque[TimedSnapshot] = collections.deque()

    def add(self, item: TimedSnapshot) -> None:
        self._items.append(item)
        while self._items[0].lead_time < item.lead_time - self.window:
            self._items.popleft()

    @property
    def rate(self) -> float:
        return cycle_rate(self._items[0], self._items[-1])


# A node whose data is older than this many bus cycles is stale (it answers every cycle when all is well).
STALE_CYCLES = 5
# The host's side: no snapshot for this long (or STALE_CYCLES cycles, if longer) and the link is stale.
# Not shorter: a loaded host is late to read by tens of milliseconds without anything being wrong.
LINK_STALE_S = 0.25
DEFAULT_GIVE_UP_S = 10.0


class _LinkWatch:
    """Whether what the monitor shows is live, from the host's side: the link is `up`, `stale` (connected,
    but no snapshot for a while: the lead hangs or is frozen) or `lost` (the port went away; the link
    reopens it and the bus client shakes hands again when it is back). Transitions become events."""

    def __init__(self, bus: BusClient, now: float):
        self.bus = bus
        self.state = "up"
        self.since = now  # when the current state began
        self.connections = bus.link.connections
        self.reconnects = 0

    def update(self, latest: TimedSnapshot, now: float, stale_after: float) -> list[dict]:
        events = []
        if self.bus.link.connections != self.connections:
            self.connections = self.bus.link.connections
            self.reconnects += 1
        silent = now - latest.host_time
        state = "lost" if not self.bus.link.connected else "stale" if silent > stale_after else "up"
        if state != self.state:
            lasted = now - self.since
            if state == "up":
                events.append({"event": "link_back", "after_s": round(lasted, 3), "reconnects": self.reconnects,
                               "text": f"{self.bus.port}: data again after {lasted:.1f} s without"})
            elif state == "lost":
                events.append({"event": "link_lost", "silent_s": round(silent, 3),
                               "text": f"{self.bus.port}: link lost (the port closed); reopening it"})
            else:
                events.append({"event": "link_stale", "silent_s": round(silent, 3),
                               "text": f"{self.bus.port}: no data for {silent:.2f} s; values shown are the last ones"})
            self.state, self.since = state, now if state == "up" else latest.host_time
        return events


def _node_state(node: Any, address: int, foreign: set[int], age_s: float | None, stale_after: float,
                link_up: bool) -> str:
    if address in foreign:
        return "other_spec"
    if age_s is None:
        return "absent"  # never heard since the lead started
    if not node.present:
        return "lost"  # heard before; its values are the last ones
    # A closed port is seen at once, before the last values age past stale_after: they are not live.
    return "stale" if age_s > stale_after or not link_up else "live"


def _monitor_state(bus: BusClient, item: TimedSnapshot, readings: _Readings, rate: float, watch: _LinkWatch,
                   now: float, period: float) -> dict:
    snap = item.snapshot
    degrees = readings.encoder_degrees(item)
    foreign = {m.node for m in bus.node_spec_mismatches()}
    silent = now - item.host_time  # the snapshot's own age on this host
    nodes = []
    for address, node in zip(NODES, snap.nodes):
        # How old the node's values are now: the lead's age of them when it sent the snapshot, plus the snapshot's.
        age_s = None if node.age_us == NEVER_HEARD_US else node.age_us / 1e6 + silent
        state = _node_state(node, address, foreign, age_s, STALE_CYCLES * period, watch.state == "up")
        known = state not in ("absent", "other_spec")
        q = [v * wire.NodeSnapshot.SCALES["imu_quat"] for v in node.imu_quat]
        nodes.append({
            "address": address,
            "present": bool(node.present),
            "state": state,  # live | stale | lost | absent | other_spec
            "age_ms": None if age_s is None else round(age_s * 1000, 3),
            "encoder_ticks": list(node.encoder_ticks) if known else None,
            "encoder_deg": [degrees.get((address, ch)) for ch in MOTORS] if known else None,
            "applied_duty": [d * wire.NodeSnapshot.SCALES["applied_duty"] for d in node.applied_duty] if known else None,
            "imu_quat": q if known else None,
            "status": _flag_names(node.status, wire.NodeStatus) if known else None,
        })
    return {
        "cycle": snap.cycle,
        "cycle_rate_hz": rate,
        "link": {"state": watch.state, "snapshot_age_ms": round(silent * 1000, 3), "reconnects": watch.reconnects},
        "stale_after_ms": round(STALE_CYCLES * period * 1000, 3),
        "lead_status": _flag_names(snap.lead_status, wire.LeadStatus),
        "pressure_kpa": readings.pressure_kpa(item),
        "dropped_snapshots": bus.dropped_snapshots,
        "nodes": nodes,
        "spec_mismatches": [{"node": m.node, "schema_hash": m.schema_hash, "message": m.message()}
                            for m in bus.node_spec_mismatches()],
        # Since the lead started (None until a BUS_STATS came): every lead-level counter.
        "lead_counters": None if (stats := bus.latest_stats) is None else
        {name: getattr(stats.message, name) for name in LEAD_COUNTERS},
    }


_LINK_TITLES = {"up": "", "stale": "[bold red]NO DATA for {age:.1f} s: values are the last ones[/bold red], ",
                "lost": "[bold red]LINK LOST {age:.1f} s ago: reopening[/bold red], "}


def _monitor_table(port: str, state: dict) -> Any:
    from rich.table import Table

    lead = ", ".join(state["lead_status"]) or "ok"
    link = state["link"]
    caption = [f"lead since start: {_counters_text(state['lead_counters'])}"] if state["lead_counters"] else []
    caption += [f"[red]{m['message']}[/red]" for m in state["spec_mismatches"]]
    caption.append(f"stale: data older than {state['stale_after_ms']:.0f} ms ({STALE_CYCLES} bus cycles)")
    title = _LINK_TITLES[link["state"]].format(age=link["snapshot_age_ms"] / 1000)
    table = Table(title=f"{port}: {title}cycle {state['cycle']}, {state['cycle_rate_hz']:.0f} cycles/s, "
                        f"pressure {state['pressure_kpa']:.1f} kPa, lead {lead}", title_justify="left",
                  caption="\n".join(caption), caption_justify="left")
    for name in ("node", "enc0 ticks", "enc0 deg", "enc1 ticks", "enc1 deg", "duty0", "duty1", "IMU w x y z", "age ms", "status"):
        table.add_column(name, justify="left" if name in ("status", "IMU w x y z") else "right")
    for n in state["nodes"]:
        age = "-" if n["age_ms"] is None else f"{n['age_ms']:.1f}"
        if n["state"] in ("absent", "other_spec"):
            why = "[red]other packet spec: reflash[/red]" if n["state"] == "other_spec" else "[red]missing (never heard)[/red]"
            table.add_row(str(n["address"]), "-", "-", "-", "-", "-", "-", "-", age, why)
            continue
        deg = [f"{d:+.1f}" if d is not None else "-" for d in n["encoder_deg"]]
        values = [str(n["encoder_ticks"][0]), deg[0], str(n["encoder_ticks"][1]), deg[1],
                  f"{n['applied_duty'][0]:+.2f}", f"{n['applied_duty'][1]:+.2f}", " ".join(f"{v:+.2f}" for v in n["imu_quat"])]
        status = ", ".join(n["status"]) or "ok"
        if n["state"] != "live":  # old values stay visible, greyed, and say how old they are
            values = [f"[dim]{v}[/dim]" for v in values]
            age = f"[bold red]{age}[/bold red]"
            status = f"[red]{'missing' if n['state'] == 'lost' else 'STALE'}[/red] (last: {status})"
        table.add_row(str(n["address"]), *values, age, status)
    return table


def run_monitor(args: argparse.Namespace) -> int:
    readings = _Readings(_load_config(args.config))
    with _bus(args) as bus:
        item = _first_snapshot(bus, 1.0)
        meter = _RateMeter()
        meter.add(item)
        start = time.monotonic()
        end = math.inf if args.duration is None else start + args.duration
        watch = _LinkWatch(bus, start)
        configured = bus.hello.config.cycle_period_us / 1e6 if bus.hello is not None else 0.0

        handshaken = start
        stats_asked = -math.inf
        metered_connection = bus.link.connections

        def update() -> tuple[dict, list[dict]]:
            nonlocal item, handshaken, stats_asked, meter, metered_connection
            if bus.fault is not None:  # reconnected to a lead that no longer fits this host
                raise CommandError(str(bus.fault))
            fresh = bus.drain_snapshots()
            if fresh and metered_connection != bus.link.connections:
                meter, metered_connection = _RateMeter(), bus.link.connections  # a lead that came back restarted its clock
            for item in fresh:
                meter.add(item)
            now = time.monotonic()
            period = 1 / meter.rate if meter.rate > 0 else (configured or 0.01)
            events = watch.update(item, now, max(STALE_CYCLES * period, LINK_STALE_S))
            if watch.state == "up":
                # The lead's counters: its periodic BUS_STATS, or asked for once a second when it sends none.
                stats = bus.latest_stats
                if (stats is None or now - stats.host_time > 1.0) and now - stats_asked > 1.0:
                    stats_asked = now
                    with contextlib.suppress(BusError, LinkError):
                        bus.request_stats(timeout=0.2)
                # A node of another packet spec appeared (or went): ask the lead which, at most once a second.
                flagged = wire.LeadStatus.node_schema_mismatch in wire.LeadStatus(item.snapshot.lead_status)
                if flagged != bool(bus.node_spec_mismatches()) and now - handshaken > 1.0:
                    handshaken = now
                    try:
                        bus.handshake()
                    except BusError as err:
                        raise CommandError(str(err)) from None
            state = _monitor_state(bus, item, readings, meter.rate, watch, time.monotonic(), period)
            silent = state["link"]["snapshot_age_ms"] / 1000
            if args.give_up and silent >= args.give_up:
                how = "the port closed" if watch.state == "lost" else "connected, but silent: frozen or hung?"
                raise CommandError(f"no data from the lead at {args.port} for {silent:.1f} s ({how}): giving up "
                                   f"(--give-up {args.give_up:g})")
            return state, events

        def wait() -> None:
            time.sleep(min(1 / args.refresh, max(0.0, end - time.monotonic())))

        state, _ = update()
        try:
            if args.json:
                while time.monotonic() < end:
                    wait()
                    state, events = update()
                    for event in events:
                        print(json.dumps(event), flush=True)
                    print(json.dumps(state), flush=True)
            else:
                from rich.console import Console
                from rich.live import Live

                console = Console()
                if not console.is_terminal:
                    console = Console(width=150)  # a log file gets the whole table, not a cut-down one
                with Live(_monitor_table(args.port, state), console=console, refresh_per_second=args.refresh) as live:
                    while time.monotonic() < end:
                        wait()
                        state, events = update()
                        for event in events:
                            live.console.print(event["text"], style=None if event["event"] == "link_back" else "bold red")
                        live.update(_monitor_table(args.port, state))
            # A loaded host reads a snapshot late now and then: one late read at the very end is not a
            # silent lead, so a stale link gets one more stale window before the verdict.
            verdict_by = time.monotonic() + LINK_STALE_S
            while watch.state == "stale" and time.monotonic() < verdict_by:
                time.sleep(0.02)
                state, _ = update()
        except KeyboardInterrupt:
            return 0  # Ctrl-C is how a live view ends
    if watch.state != "up":
        raise CommandError(f"the lead at {args.port} sent no data for the last {state['link']['snapshot_age_ms'] / 1000:.1f} s "
                           "of the monitor")
    return 0


# --- jog ------------------------------------------------------------------------------------------------


def _jog_plan(args: argparse.Namespace) -> tuple[MotorCommand, MotorRange | None]:
    """The command to send and the range to keep it in, checked before the port is opened."""
    if args.to is None and (args.duty is None or args.ms is None):
        raise UsageError("give --duty and --ms (one PWM pulse) or --to TICKS (position mode)")
    joints = JointController(_load_config(args.config))
    limits = joints.motor_range(args.node, args.motor)
    if limits is None and not args.ignore_limits:
        raise UsageError(f"node {args.node} motor {args.motor} drives no joint of {args.config}: no limits to keep it "
                         "in (pass --ignore-limits to drive it anyway)")
    if args.to is None:
        return MotorCommand(args.node, args.motor, MotorMode.PWM_PULSE, duty=args.duty, pulse_ms=args.ms), limits
    if limits is not None and not limits.contains(args.to) and not args.ignore_limits:
        raise UsageError(f"--to {args.to}: outside {limits.text()}; pass --ignore-limits to drive there anyway")
    cap = abs(args.duty) if args.duty is not None else joints.joints[limits.joint].max_duty if limits else 0.5
    return MotorCommand(args.node, args.motor, MotorMode.POSITION, target_ticks=args.to, max_duty=cap), limits


def _beyond(limits: MotorRange, ticks: int, duty: float) -> bool:
    """Would a pulse of `duty` drive an encoder at `ticks` further out of (or past the end of) `limits`?"""
    return (duty > 0 and ticks >= limits.high) or (duty < 0 and ticks <= limits.low)


def run_jog(args: argparse.Namespace) -> int:
    command, limits = _jog_plan(args)
    guard = None if args.ignore_limits else limits
    pulse = command.mode == MotorMode.PWM_PULSE
    ms = args.ms if args.ms is not None else 2000
    stopped_at = None
    with _bus(args) as bus:
        _first_snapshot(bus, 1.0)
        before = bus.latest
        node = before.snapshot.nodes[args.node - 1]
        if not node.present:
            raise CommandError(f"node {args.node} does not answer on the bus (see `panovine bus scan`)")
        lead_flags = _flag_names(before.snapshot.lead_status, wire.LeadStatus)
        if "estop" in lead_flags:
            raise CommandError("the lead is e-stopped: nothing would move (clear the e-stop first)")
        start_ticks = int(node.encoder_ticks[args.motor])
        if pulse and guard is not None and _beyond(guard, start_ticks, args.duty):
            raise CommandError(f"node {args.node} motor {args.motor} is at {start_ticks} ticks, at or past the end of "
                               f"{guard.text()}: a {args.duty:+g} pulse would drive it further (--ignore-limits "
                               "drives it anyway)")
        bus.drain_snapshots()
        bus.send_motor_commands([command])
        sent = bus.latest  # the command starts after this snapshot's cycle
        # Done on the lead's clock, not this host's: a host that lags or buffers never reads a pulse half-run.
        done_at = sent.lead_time + ms / 1000 + args.settle
        deadline = time.monotonic() + ms / 1000 + args.settle + args.timeout
        after = None
        while after is None:
            try:
                item = bus.next_snapshot(max(0.0, deadline - time.monotonic()))
            except BusError:
                raise CommandError(f"the lead at {bus.port} stopped sending BUS_SNAPSHOTs during the jog") from None
            ticks = int(item.snapshot.nodes[args.node - 1].encoder_ticks[args.motor])
            if pulse and guard is not None and stopped_at is None and _beyond(guard, ticks, args.duty):
                bus.stop_motors()  # the limit, not the pulse's end: brake now
                stopped_at = ticks
                done_at = min(done_at, item.lead_time + args.settle)
            if item.lead_time >= done_at:
                after = item
    ticks_before = list(before.snapshot.nodes[args.node - 1].encoder_ticks)
    ticks_after = list(after.snapshot.nodes[args.node - 1].encoder_ticks)
    change = ticks_after[args.motor] - ticks_before[args.motor]
    data = {"node": args.node, "motor": args.motor, "mode": command.mode.value, "duty": args.duty, "ms": ms,
            "target_ticks": args.to, "ticks_before": ticks_before, "ticks_after": ticks_after, "change": change,
            "limits": None if limits is None else [limits.low, limits.high], "stopped_at_limit": stopped_at}
    what = (f"{args.duty:+.2f} duty for {args.ms} ms" if pulse else f"position mode to {args.to} ticks for {ms} ms")
    text = (f"node {args.node} motor {args.motor}: {what} moved encoder {args.motor} "
            f"{ticks_before[args.motor]} -> {ticks_after[args.motor]} ({change:+d} ticks)")
    if stopped_at is not None:
        text += f"\nbraked at {stopped_at} ticks, the end of {guard.text()}"
    if change == 0:
        text += "\nno movement: check the motor's power, wiring and the node's status flags (`panovine bus monitor`)"
    _emit(args, data, text)
    if stopped_at is not None and args.json:
        note(f"braked at {stopped_at} ticks, the end of {guard.text()}")
    return 0


# --- stats ----------------------------------------------------------------------------------------------


def _progress(total: float, desc: str) -> Any:
    from panovine.progress import progress_bar

    return progress_bar(total=round(total, 1), desc=desc, unit="s", leave=False, bar_format="{desc}: {bar} {n:.1f}/{total:.1f} s")


def _watch(bus: BusClient, duration: float, desc: str) -> list[TimedSnapshot]:
    """Every snapshot over `duration` seconds, with a progress bar on a terminal."""
    items: list[TimedSnapshot] = []
    start = time.monotonic()
    with _progress(duration, desc) as bar:
        while (elapsed := time.monotonic() - start) < duration:
            time.sleep(min(0.05, duration - elapsed))
            items += bus.drain_snapshots()
            bar.n = round(min(elapsed, duration), 1)
            bar.refresh()
    return items + bus.drain_snapshots()


def _difference(after: Any, before: Any) -> dict[str, int]:
    start = dict(wire.flatten(before))
    return {path: value - start[path] for path, value in wire.flatten(after)}


def _latency_histogram(items: list[TimedSnapshot]) -> dict:
    offsets = np.array([i.host_time - i.lead_time for i in items])
    latency_ms = (offsets - offsets.min()) * 1000 if offsets.size else offsets
    counts, _ = np.histogram(latency_ms, bins=np.array(LATENCY_EDGES_MS))
    bins = [{"from_ms": lo, "to_ms": None if math.isinf(hi) else hi, "count": int(c)}
            for lo, hi, c in zip(LATENCY_EDGES_MS, LATENCY_EDGES_MS[1:], counts)]
    pct = (lambda q: float(np.percentile(latency_ms, q))) if latency_ms.size else (lambda q: 0.0)
    return {"bins": bins, "p50_ms": pct(50), "p99_ms": pct(99), "max_ms": pct(100)}


def run_stats(args: argparse.Namespace) -> int:
    with _bus(args) as bus:
        _first_snapshot(bus, 1.0)
        first = bus.request_stats(timeout=1.0).message
        items = _watch(bus, args.duration, "watching the bus")
        last = bus.request_stats(timeout=1.0).message
        dropped = bus.dropped_snapshots
        mismatches = node_spec_mismatches(bus.handshake())  # as the lead sees the nodes now
    if not items:
        raise CommandError(f"no BUS_SNAPSHOT from {args.port} during {args.duration:g} s")
    cycles = [i.snapshot.cycle for i in items]
    span = items[-1].host_time - items[0].host_time
    delta = _difference(last, first)
    latest = items[-1].snapshot
    nodes = []
    for address in NODES:
        k = address - 1
        own = {f.name: delta[f"nodes[{k}].node.{f.name}"] for f in wire.SPEC.records["NodeCounters"].fields}
        lead_view = {f.name: delta[f"nodes[{k}].{f.name}"] for f in wire.SPEC.records["NodeStats"].fields if f.name != "node"}
        nodes.append({
            "address": address,
            "present": bool(latest.nodes[k].present),
            "present_fraction": sum(bool(i.snapshot.nodes[k].present) for i in items) / len(items),
            "lead": lead_view,
            "node": own,
        })
    lead = {name: delta[name] for name in ("cycles", "cycle_overruns", *LEAD_COUNTERS)}
    data = {
        "port": args.port,
        "duration_s": span,
        "snapshots": len(items),
        "cycle_rate_hz": cycle_rate(items[0], items[-1]),
        "snapshots_per_s_received": (len(items) - 1) / span if span > 0 else 0.0,
        "snapshots_lost": (cycles[-1] - cycles[0] + 1) - len(items),  # cycle numbers never seen on the host
        "snapshots_dropped_by_host": dropped,
        "lead": lead,
        "nodes": nodes,
        "latency": _latency_histogram(items),
        "spec_mismatches": [m.message() for m in mismatches],
    }
    _emit(args, data, _stats_text(data))
    return 0


def _stats_text(data: dict) -> str:
    lead = data["lead"]
    lines = [
        f"{data['port']}: {data['cycle_rate_hz']:.1f} bus cycles/s (lead clock); {data['snapshots']} snapshots in "
        f"{data['duration_s']:.2f} s ({data['snapshots_per_s_received']:.1f}/s), {data['snapshots_lost']} lost on the "
        f"link, {data['snapshots_dropped_by_host']} dropped by this host",
        "lead over the window: " + _counters_text(lead),
        "",
        f"{'node':>4} {'present':>8} {'seen':>5} | {'reports':>7} {'timeouts':>8} {'crc':>4} {'framing':>7} {'gaps':>5} "
        f"| node: {'rx ok':>6} {'crc':>4} {'framing':>7} {'overrun':>7} {'gaps':>5} {'cmd t/o':>7} {'schema':>6}",
    ]
    for n in data["nodes"]:
        le, no = n["lead"], n["node"]
        lines.append(
            f"{n['address']:>4} {'yes' if n['present'] else 'MISSING':>8} {n['present_fraction']:>5.0%} | "
            f"{le['reports_ok']:>7} {le['timeouts']:>8} {le['crc_errors']:>4} {le['framing_errors']:>7} {le['seq_gaps']:>5} "
            f"|       {no['rx_ok']:>6} {no['crc_errors']:>4} {no['framing_errors']:>7} {no['overruns']:>7} "
            f"{no['seq_gaps']:>5} {no['command_timeouts']:>7} {no['schema_mismatches']:>6}"
        )
    if data["spec_mismatches"]:
        lines += ["", *data["spec_mismatches"]]
    lat = data["latency"]
    lines += ["", f"snapshot latency over the fastest (p50 {lat['p50_ms']:.2f} ms, p99 {lat['p99_ms']:.2f} ms, "
                  f"max {lat['max_ms']:.2f} ms):"]
    most = max((b["count"] for b in lat["bins"]), default=0) or 1
    for b in lat["bins"]:
        label = f"{b['from_ms']:g}-{b['to_ms']:g} ms" if b["to_ms"] is not None else f">= {b['from_ms']:g} ms"
        lines.append(f"  {label:>12} {b['count']:>7} {'#' * round(40 * b['count'] / most)}")
    return "\n".join(lines)


# --- capture / decode -------------------------------------------------------------------------------


def run_capture(args: argparse.Namespace) -> int:
    port = _port(args)
    output_arg("FILE", args.file, overwrite=args.force)
    frames_by_type: collections.Counter[str] = collections.Counter()  # decoded live, to compare with `decode`
    start = time.monotonic()
    end = math.inf if args.duration is None else start + args.duration
    # Written under a temporary name: a capture that failed leaves nothing, and FILE appears whole.
    with staged(args.file, replace=args.force) as partial:
        try:
            writer = CaptureWriter(partial, port)
        except CaptureError as err:
            raise CommandError(str(err).replace(str(partial), str(args.file))) from None
        link = SerialLink(port, on_raw=writer, on_packet=lambda received: frames_by_type.update([received.message.NAME]),
                          reconnect=False)
        with writer, link:
            link.send(wire.Hello(nonce=0))  # so the capture records which firmware answered
            try:
                while time.monotonic() < end and link.connected:
                    time.sleep(min(0.05, max(0.0, end - time.monotonic())))
                    if not link.bytes_received and time.monotonic() - start > args.timeout:
                        raise CommandError(f"nothing received from {port} within {args.timeout:g} s of HELLO: is it a "
                                           f"running PanoVine lead? (no capture written)")
            except KeyboardInterrupt:
                pass  # Ctrl-C is how an open-ended capture ends
            lost = not link.connected
        if link.bytes_received == 0:
            raise CommandError(f"nothing received from {port}" + (" before it disappeared" if lost else "")
                               + " (no capture written)")
    # Counted once the link is closed: its reader may still have been handing bytes to the file till then.
    stats = link.decoder_stats
    received = link.bytes_received
    bad = stats.rejected
    data = {"file": str(args.file), "duration_s": time.monotonic() - start, "bytes_received": received,
            "frames_ok": stats.frames_ok, "frames_bad": bad, "frames_by_type": dict(frames_by_type), "device_lost": lost}
    _emit(args, data, f"captured {received} bytes from {port} in {data['duration_s']:.1f} s into {args.file}: "
                      f"{stats.frames_ok} frames, {bad} bad")
    if lost:  # what came before is kept: it is a whole capture of what the link carried
        raise CommandError(f"{port} disappeared after {data['duration_s']:.1f} s: {args.file} holds the capture up to there")
    return 0


def run_decode(args: argparse.Namespace) -> int:
    try:
        capture = decode_capture(args.file)
    except CaptureError as err:
        raise CommandError(str(err)) from None
    corrupt = sum(not f.ok for f in capture.frames)
    notes = [f"{len(b)} bytes after the last {d} delimiter (frame still in progress)" for d, b in capture.unfinished.items()]
    if capture.truncated_bytes:
        notes.append(f"the capture ends in a cut-short record ({capture.truncated_bytes} bytes ignored)")
    if args.json:
        print(json.dumps({"header": capture.header, "frames": [frame_record(f) for f in capture.frames],
                          "corrupt": corrupt, "notes": notes}))
        return 0
    header = capture.header
    print(f"capture of {header.get('port')} (host packet spec 0x{header.get('host_schema_hash', 0):08X})")
    print(FRAME_TABLE_HEADER)
    for frame in capture.frames:
        print(frame_line(frame))
    print(f"{len(capture.frames)} frames, {corrupt} corrupt")
    for note in notes:
        print(note)
    return 0


# --- set-address -----------------------------------------------------------------------------------


def _option_error(message: str) -> str:
    """A codec range error on SET_NODE_CONFIG.config.<field> as the option that set it says it."""
    prefix = "SET_NODE_CONFIG.config."
    if not message.startswith(prefix):
        return message
    field, _, rest = message[len(prefix):].partition(" ")
    return f"--{field.replace('_', '-')} {rest}"


def run_set_address(args: argparse.Namespace) -> int:
    given = {f.name: getattr(args, f.name) for f in NODE_SETTINGS if getattr(args, f.name) is not None}
    try:  # range checks of what was given, before opening the port (the fields not given encode as valid)
        wire.encode(wire.SetNodeConfig(node=args.node, config=wire.NodeConfigData(address=args.to, **given)))
    except wire.ProtocolValueError as err:
        raise CommandError(_option_error(str(err))) from None
    with _bus(args) as bus:
        nodes = bus.hello.nodes
        if not nodes[args.node - 1].present:
            raise CommandError(f"no node answers at address {args.node} (see `panovine bus scan`)")
        if args.to != args.node and nodes[args.to - 1].present:
            raise CommandError(f"address {args.to} is taken by another node; move that one first")
        old = nodes[args.node - 1].config
        config = dataclasses.replace(old, address=args.to, **given)
        try:
            bus.set_node_config(args.node, config, timeout=3.0)
        except BusError as err:
            raise CommandError(f"node {args.node} did not take address {args.to}: {err}") from None
    changed = [f"{name} {getattr(old, name):g} -> {value:g}" for name, value in dataclasses.asdict(config).items()
               if name != "address" and getattr(old, name) != value]
    kept = "also changed " + ", ".join(changed) if changed else "every other setting kept"
    _emit(args, {"node": args.node, "address": args.to, "config": dataclasses.asdict(config),
                 "previous_config": dataclasses.asdict(old)},
          f"node {args.node} now answers at address {args.to} ({kept})")
    return 0
