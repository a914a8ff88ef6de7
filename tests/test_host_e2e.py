"""End to end: the host library and `panovine bus` against the natively compiled firmware behind a real
pseudo-terminal, opened with pyserial exactly like the robot's USB port.

Two ways to run the simulation: `panovine firmware-sim` as its own process (what a user runs), and the
same pty loop in-process where a test must reach into the simulation (power a node off, build it from
another packet spec, read the motor drivers at the instant the host dies)."""

from __future__ import annotations

import dataclasses
import json
import math
import queue
import shutil
import signal
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pytest
import yaml

from host_bus_support import wait_until
from panovine import protocol as wire
from panovine.app.cli import main
from panovine.host.bus_client import BusClient
from panovine.host.capture import decode_capture
from panovine.host.config import load_example
from panovine.host.joint_control import JointController
from panovine.host.serial_link import RX

from panovine.firmware.native import SimBus
from panovine.firmware.pty_link import PtyLink, run

REPO = Path(__file__).resolve().parent.parent
HOST_TIMEOUT_S = 0.25  # the lead's default host_timeout_ms
PATIENT = ("--timeout", "5")  # HELLO timeout for a simulator sharing two loaded cores with the suite
pytestmark = pytest.mark.skipif(shutil.which("cmake") is None, reason="the native firmware build needs cmake")


def bus(capsys, *argv: str) -> tuple[int, Any, str]:
    """Run `panovine bus ...`; (exit code, parsed JSON or text, stderr)."""
    code = main(["bus", *argv])
    out, err = capsys.readouterr()
    return code, (json.loads(out) if "--json" in argv and code == 0 else out), err


# --- the simulation as a user runs it ------------------------------------------------------------------


@pytest.fixture(scope="module")
def sim_port(tmp_path_factory):
    """`panovine firmware-sim --nodes 6 --link PATH` in its own process, for the whole module."""
    link = tmp_path_factory.mktemp("sim") / "lead"
    proc = subprocess.Popen([sys.executable, "-m", "panovine", "firmware-sim", "--nodes", "6", "--link", str(link), "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        wait_until(lambda: link.is_symlink() or proc.poll() is not None, 120, "the simulator's pty")
        if proc.poll() is not None:
            pytest.fail(f"panovine firmware-sim exited: {proc.stdout.read()}")
        with BusClient(str(link), handshake_timeout=5) as client:  # the nodes join within their boot time
            client.wait_for_snapshot(lambda item: all(item.present()), 5)
        yield str(link)
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=10)


def test_scan_finds_six_nodes(capsys, sim_port):
    code, data, _ = bus(capsys, "scan", "--port", sim_port, *PATIENT, "--json")
    assert code == 0
    assert [n["address"] for n in data["nodes"]] == [1, 2, 3, 4, 5, 6]
    assert all(n["present"] and n["firmware"] and n["reset_cause"] == "power_on" for n in data["nodes"])
    assert data["lead"]["schema_hash"] == wire.SCHEMA_HASH
    assert data["lead"]["config"]["bus_baud"] == 2_000_000 and data["lead"]["config"]["enabled_mask"] == 0x3F
    assert [n["config"]["address"] for n in data["nodes"]] == [1, 2, 3, 4, 5, 6]  # each node's stored settings
    assert all(n["config"]["command_timeout_ms"] == 200 for n in data["nodes"])


@pytest.mark.parametrize("node, motor", [(2, 0), (5, 1)])
def test_jog_moves_the_motor_in_the_commanded_direction(capsys, sim_port, node, motor):
    for duty in (0.4, -0.4):
        code, data, _ = bus(capsys, "jog", "--port", sim_port, *PATIENT, "--node", str(node), "--motor", str(motor),
                            "--duty", str(duty), "--ms", "150", "--json")
        assert code == 0
        assert data["change"] * duty > 0 and abs(data["change"]) > 500
        other = 1 - motor  # braked throughout
        assert abs(data["ticks_after"][other] - data["ticks_before"][other]) < 50


def test_position_mode_reaches_joint_angle_targets_through_the_calibration(sim_port):
    config = load_example()
    joints = JointController(config)
    target = np.radians([20.0, -15.0, 35.0, 0.0, -30.0, 8.0])
    with BusClient(sim_port) as client:
        client.send_motor_commands(joints.position(target).motors)
        reached = client.wait_for_snapshot(  # (a generous deadline: a loaded machine runs the sim late)
            lambda item: np.all(np.abs(joints.joint_angles(joints.encoder_vector(item.ticks())) - target)
                                < math.radians(0.5)), 20.0)
        ticks = joints.encoder_vector(reached.ticks())
        per_encoder = config.calibration.encoder_angles(ticks)
        assert np.allclose(per_encoder, target[:, None], atol=math.radians(0.5))  # both motors of every joint


def test_capture_then_decode_reproduces_the_frames(capsys, sim_port, tmp_path):
    path = tmp_path / "sim.pvcap"
    # 2 s at the sim's ~600 cycles/s: the 100 snapshots asked for below arrive even if the sim runs slowly.
    code, live, _ = bus(capsys, "capture", "--port", sim_port, *PATIENT, str(path), "--duration", "2", "--json")
    assert code == 0 and live["frames_bad"] <= 1  # at most the frame the capture started inside
    capture = decode_capture(path)
    rx = [f for f in capture.frames if f.direction == RX and f.ok]
    offline: dict[str, int] = {}
    for f in rx:
        offline[f.packet.message.NAME] = offline.get(f.packet.message.NAME, 0) + 1
    assert offline == live["frames_by_type"] and len(rx) == live["frames_ok"]
    cycles = [f.packet.message.cycle for f in rx if isinstance(f.packet.message, wire.BusSnapshot)]
    assert len(cycles) > 100 and cycles == list(range(cycles[0], cycles[0] + len(cycles)))  # none missing
    hello = [f.packet.message for f in rx if isinstance(f.packet.message, wire.HelloReply)]
    assert hello and hello[0].schema_hash == wire.SCHEMA_HASH
    code, decoded, _ = bus(capsys, "decode", str(path), "--json")
    assert code == 0 and len(decoded["frames"]) == len(capture.frames)


def test_monitor_and_stats_show_every_node(capsys, sim_port):
    code, data, _ = bus(capsys, "stats", "--port", sim_port, *PATIENT, "--duration", "0.5", "--json")
    assert code == 0
    assert all(n["present"] and n["present_fraction"] == 1 for n in data["nodes"])
    assert data["cycle_rate_hz"] > 250 and data["snapshots_lost"] == 0
    assert all(n["lead"]["reports_ok"] > 100 and n["lead"]["timeouts"] == 0 for n in data["nodes"])
    code, text, _ = bus(capsys, "monitor", "--port", sim_port, *PATIENT, "--duration", "0.3")
    assert code == 0 and "cycles/s" in text and text.count("missing") == 0


# --- the same pty loop in-process, for tests that reach into the simulation ---------------------------


class InProcessSim:
    """SimBus + PtyLink + the real-time loop of `panovine firmware-sim` on a thread. `call(fn)` runs
    fn(sim) on that thread between two steps (the simulation is not thread-safe) and returns its result."""

    def __init__(self, link: Path, **sim_options: Any):
        self.sim = SimBus(6, **sim_options)
        self.pty = PtyLink(self.sim, link)
        self.path = str(link)
        self._calls: queue.SimpleQueue = queue.SimpleQueue()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=run, args=(self.pty,),
                                        kwargs=dict(realtime=True, stop=self._stop, on_step=self._on_step), daemon=True)
        self._thread.start()

    def _on_step(self, _: float) -> None:
        while not self._calls.empty():
            fn, box, done = self._calls.get()
            box.append(fn(self.sim))
            done.set()

    def call(self, fn: Callable[[Any], Any]) -> Any:
        box: list = []
        done = threading.Event()
        self._calls.put((fn, box, done))
        assert done.wait(5), "the simulation thread stopped"
        return box[0]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.pty.close()
        self.sim.close()


@pytest.fixture
def inprocess(tmp_path):
    sim = InProcessSim(tmp_path / "lead")
    yield sim
    sim.close()


def all_motors_stopped(sim) -> tuple[float, bool]:
    return sim.now, all(out.stopped for _, _, out in sim.motor_outputs())


def test_a_killed_node_is_missing_in_stats_within_a_second_and_back_after_restart(capsys, inprocess):
    with BusClient(inprocess.path, handshake_timeout=5) as client:
        client.wait_for_snapshot(lambda item: all(item.present()), 5)
        inprocess.call(lambda sim: sim.set_power(3, False))
        gone = client.wait_for_snapshot(lambda item: not item.present()[2], 10)  # deadline for a loaded machine
        # Timed on the lead's (simulated) clock: the node's data age in the first snapshot without it covers
        # the time since the power-off, which came after that node's last report.
        assert gone.snapshot.nodes[2].age_us < 1_000_000 and all(gone.present()[k] for k in (0, 1, 3, 4, 5))
    code, data, _ = bus(capsys, "stats", "--port", inprocess.path, *PATIENT, "--duration", "0.3", "--json")
    assert code == 0
    assert [n["present"] for n in data["nodes"]] == [True, True, False, True, True, True]
    assert data["nodes"][2]["present_fraction"] == 0 and data["cycle_rate_hz"] > 250  # the others keep their rate
    inprocess.call(lambda sim: sim.set_power(3, True))
    with BusClient(inprocess.path, handshake_timeout=5) as client:  # it boots and is re-probed: wait for that
        client.wait_for_snapshot(lambda item: item.present()[2], 10)
    code, data, _ = bus(capsys, "stats", "--port", inprocess.path, *PATIENT, "--duration", "0.3", "--json")
    assert code == 0 and data["nodes"][2]["present"] and data["nodes"][2]["lead"]["reports_ok"] > 0


def test_set_address_moves_a_node_to_a_free_address(capsys, inprocess):
    inprocess.call(lambda sim: sim.set_power(6, False))  # address 6 becomes free
    wait_until(lambda: not bus(capsys, "scan", "--port", inprocess.path, *PATIENT, "--json")[1]["nodes"][5]["present"], 15,
               "node 6 to drop out")
    with BusClient(inprocess.path, handshake_timeout=5) as client:  # a setting of its own, to be kept
        stored = client.set_node_config(5, stall_timeout_ms=1234, timeout=5)
    code, text, err = bus(capsys, "set-address", "--port", inprocess.path, *PATIENT, "--node", "5", "--to", "6")
    assert code == 0, err
    assert "node 5 now answers at address 6 (every other setting kept)" in text
    code, data, _ = bus(capsys, "scan", "--port", inprocess.path, *PATIENT, "--json")
    assert [n["present"] for n in data["nodes"]] == [True, True, True, True, False, True]
    assert data["nodes"][5]["config"] == {**dataclasses.asdict(stored), "address": 6}
    assert inprocess.call(lambda sim: sim.node_info(5).address) == 6  # unit 5 keeps its number, not its address


def test_host_process_killed_stops_the_motors_within_the_host_timeout(inprocess):
    script = f"""
import time
from panovine.host.bus_client import BusClient
from panovine.host.bus_client import MotorCommand, MotorMode
client = BusClient({inprocess.path!r}, keepalive_period=0.05, handshake_timeout=10)
client.connect()
client.send_motor_commands(
    [MotorCommand(n, 0, MotorMode.PWM_PULSE, duty=0.3, pulse_ms=30000) for n in range(1, 4)]
    + [MotorCommand(n, 1, MotorMode.POSITION, target_ticks=10**7, max_duty=0.3) for n in range(4, 7)])
print("commanded", flush=True)
time.sleep(60)
"""
    child = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        line = child.stdout.readline().strip()
        assert line == "commanded", line + child.stdout.read() if child.poll() is not None else line
        commanded = inprocess.call(lambda sim: sim.now)
        wait_until(lambda: inprocess.call(lambda sim: sim.now) > commanded + 0.6, 5, "0.6 s of simulated time")
        now, stopped = inprocess.call(all_motors_stopped)
        assert child.poll() is None, f"the host process died: {child.stdout.read()}"
        assert not stopped  # the keep-alive holds the command long after the host last called
        child.send_signal(signal.SIGKILL)
        child.wait(5)
        killed = inprocess.call(lambda sim: sim.now)
        stopped_at = wait_until(lambda: (lambda t, s: s and t)(*inprocess.call(all_motors_stopped)), 3,
                                "every motor to stop")
        assert stopped_at - killed <= HOST_TIMEOUT_S + 0.02
    finally:
        child.kill()
        child.wait(5)


@pytest.fixture(scope="module")
def foreign_protocol_include() -> Path:
    """A protocol header generated from a copy of the spec with one extra message: same version and
    layouts the firmware uses, another schema hash. Kept under build/ so the rebuild is incremental."""
    root = REPO / "build" / "host-e2e-foreign-spec"
    spec = yaml.safe_load((REPO / "protocol" / "spec.yaml").read_text())
    spec["messages"]["VENDOR_EXTRA"] = {"id": 0x30, "direction": "host->lead", "doc": "only in the foreign spec",
                                        "fields": [{"name": "value", "type": "u32", "doc": "anything"}]}
    root.mkdir(parents=True, exist_ok=True)
    path = root / "spec.yaml"
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    assert main(["protocol", "generate", "--spec", str(path), "--root", str(root)]) == 0
    return root / "firmware" / "lib" / "panovine_protocol"


def test_firmware_built_from_another_spec_is_refused_with_the_schema_message(capsys, tmp_path, foreign_protocol_include):
    sim = InProcessSim(tmp_path / "foreign", protocol_include=foreign_protocol_include)
    try:
        foreign_hash = sim.sim.schema_hash
        code, _, err = bus(capsys, "scan", "--port", sim.path, "--timeout", "3")
    finally:
        sim.close()
    assert foreign_hash != wire.SCHEMA_HASH
    assert code == 1 and len(err.strip().splitlines()) == 1
    assert f"0x{foreign_hash:08X}" in err and f"0x{wire.SCHEMA_HASH:08X}" in err
    assert "firmware and host were built from different packet specs — reflash the lead" in err
