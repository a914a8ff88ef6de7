"""Host link benchmark: how many BUS_SNAPSHOTs per second the host library receives and decodes from the
simulated lead (`panovine firmware-sim` in its own process, behind a pty), and the host's CPU share at
500 snapshots/s (process CPU time over wall time, all threads of this process).

Baseline, same run and same stream: a bare pyserial loop that only reads the bytes (no decoding, no
client). The ratio says what decoding and the BusClient cost on top of moving the bytes at all.

Phases:
  client_500  BusClient at a 2000 us bus cycle (500 snapshots/s), real time
  raw_500     the bare reader on the same stream
  client_max  BusClient with the bus as fast as the wire allows (cycle 0) at the default 2 Mbaud, real time
  client_fast the simulator run with --fast (virtual time as fast as it computes): the host reads flat out;
              snapshots the host could not take are lost when the simulator's pty buffer overflows

    .venv/bin/python bench/host_link.py [--seconds 5]
Goal (issue 4): the host keeps up with the fastest bus cycle with < 25% of one core.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

from panovine.host.bus_client import BusClient
from panovine.host.serial_link import open_port

GOAL_CPU_SHARE = 0.25


@contextmanager
def firmware_sim(link: Path, fast: bool):
    argv = [sys.executable, "-m", "panovine", "firmware-sim", "--nodes", "6", "--link", str(link), "--quiet"]
    proc = subprocess.Popen(argv + (["--fast"] if fast else []), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 180  # the first run builds the native library
        while not link.is_symlink():
            if proc.poll() is not None or time.monotonic() > deadline:
                raise SystemExit(f"panovine firmware-sim did not start: {proc.stderr.read()}")
            time.sleep(0.05)
        yield proc
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=10)


class CpuMeter:
    def __enter__(self) -> "CpuMeter":
        self.cpu, self.wall = time.process_time(), time.monotonic()
        return self

    def __exit__(self, *exc: object) -> None:
        self.cpu = time.process_time() - self.cpu
        self.wall = time.monotonic() - self.wall

    @property
    def share(self) -> float:
        return self.cpu / self.wall


def measure_client(client: BusClient, seconds: float) -> dict:
    """Consume every snapshot for `seconds`, as a control loop would."""
    client.drain_snapshots()
    dropped_before, count, first_cycle, last_cycle = client.dropped_snapshots, 0, None, None
    with CpuMeter() as meter:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            time.sleep(0.01)  # a 100 Hz consumer: the queue absorbs the bursts
            for item in client.drain_snapshots():
                count += 1
                first_cycle = item.snapshot.cycle if first_cycle is None else first_cycle
                last_cycle = item.snapshot.cycle
    expected = (last_cycle - first_cycle + 1) if count else 0
    return {"snapshots_per_s": count / meter.wall, "cpu_share": meter.share, "snapshots": count,
            "lost": expected - count, "dropped_by_queue": client.dropped_snapshots - dropped_before}


def measure_raw(port: str, seconds: float) -> dict:
    """Bytes only: the cheapest possible reader of the same stream."""
    ser = open_port(port)
    received, delimiters = 0, 0
    try:
        ser.reset_input_buffer()
        with CpuMeter() as meter:
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                data = ser.read(ser.in_waiting or 1)
                received += len(data)
                delimiters += data.count(0)
    finally:
        ser.close()
    return {"frames_per_s": delimiters / meter.wall, "bytes_per_s": received / meter.wall, "cpu_share": meter.share}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0, help="length of each measured phase (default 5)")
    args = parser.parse_args()
    results: dict[str, dict] = {}
    with tempfile.TemporaryDirectory() as tmp:
        link = Path(tmp) / "lead"
        with firmware_sim(link, fast=False):
            with BusClient(str(link), handshake_timeout=10, queue_size=4096) as client:
                # The lead's own settings (read back), with the cycle period and rate of the phase.
                client.set_config(cycle_period_us=2000, bus_baud=2_000_000)
                time.sleep(0.5)  # the nodes settle into the new cycle
                results["client_500"] = measure_client(client, args.seconds)
            results["raw_500"] = measure_raw(str(link), args.seconds)
            with BusClient(str(link), handshake_timeout=10, queue_size=4096) as client:
                client.set_config(cycle_period_us=0, bus_baud=2_000_000)
                time.sleep(0.5)
                results["client_max"] = measure_client(client, args.seconds)
        with firmware_sim(link, fast=True):
            with BusClient(str(link), handshake_timeout=10, queue_size=4096) as client:
                client.set_config(cycle_period_us=0, bus_baud=2_000_000)
                time.sleep(0.5)
                results["client_fast"] = measure_client(client, args.seconds)
    c500, raw = results["client_500"], results["raw_500"]
    for name, r in results.items():
        print(f"{name:>12}: " + ", ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}" for k, v in r.items()),
              file=sys.stderr)
    summary = {
        "snapshots_per_s_at_2000us_cycle": round(c500["snapshots_per_s"], 1),
        "cpu_share_at_500_per_s": round(c500["cpu_share"], 4),
        "raw_reader_cpu_share_at_500_per_s": round(raw["cpu_share"], 4),
        "cpu_ratio_client_vs_raw_reader": round(c500["cpu_share"] / raw["cpu_share"], 2) if raw["cpu_share"] else None,
        "snapshots_lost_at_500_per_s": c500["lost"],
        "fastest_cycle_snapshots_per_s": round(results["client_max"]["snapshots_per_s"], 1),
        "fastest_cycle_cpu_share": round(results["client_max"]["cpu_share"], 4),
        "fastest_cycle_snapshots_lost": results["client_max"]["lost"],
        "flat_out_snapshots_per_s": round(results["client_fast"]["snapshots_per_s"], 1),
        "flat_out_cpu_share": round(results["client_fast"]["cpu_share"], 4),
        "flat_out_lost_fraction": round(results["client_fast"]["lost"] / max(1, results["client_fast"]["lost"] + results["client_fast"]["snapshots"]), 4),
        "goal_cpu_share": GOAL_CPU_SHARE,
        "meets_goal": c500["cpu_share"] < GOAL_CPU_SHARE and results["client_max"]["cpu_share"] < GOAL_CPU_SHARE
                      and results["client_max"]["lost"] == 0,
        "cores": os.cpu_count(),
        "seconds_per_phase": args.seconds,
    }
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
