"""Bus cycle rate of the firmware on the simulated RS-485 bus, against the wire limit of the same run.

For 6 nodes at 1, 2 and 6 Mbaud (cycle period 0: as fast as the wire allows) it measures full cycles per
second of virtual time and the bytes each pair actually carried per cycle; the wire limit is the byte rate
(baud / 10) over the busier pair's bytes per cycle, and the ratio says how close the pipelined schedule
gets to it. Then the same at 2 Mbaud with a byte error rate of 1e-3 on both pairs. Prints one JSON line.

    .venv/bin/python bench/bus_cycle.py [--seconds 2]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

from panovine import protocol as P
from panovine.firmware import SimBus

BAUDS = (1_000_000, 2_000_000, 6_000_000)


def _current_config(sim: SimBus, decoder: P.FrameDecoder) -> P.BusConfig:
    """The lead's bus settings, read back with a HELLO."""
    sim.host_write(P.encode(P.Hello(nonce=1)))
    for _ in range(100):
        sim.advance(1e-3)
        replies = [p.message for p in decoder.feed(sim.host_read()) if isinstance(p.message, P.HelloReply)]
        if replies:
            return replies[0].config
    raise RuntimeError("the lead did not answer HELLO")


def _settle(sim: SimBus, baud: int) -> None:
    decoder = P.FrameDecoder()
    # The lead's own settings, run as fast as the wire allows at `baud`, without periodic BUS_STATS.
    config = dataclasses.replace(_current_config(sim, decoder), cycle_period_us=0, stats_period_ms=0, bus_baud=baud)
    sim.host_write(P.encode(P.SetConfig(config=config)))
    for _ in range(3000):  # up to 3 s: the locals hunt for a new rate
        sim.advance(1e-3)
        snaps = [p.message for p in decoder.feed(sim.host_read()) if isinstance(p.message, P.BusSnapshot)]
        if snaps and all(n.present for n in snaps[-1].nodes) and all(sim.node_info(u).baud == baud for u in range(1, 7)):
            return
    raise RuntimeError(f"the nodes did not all join at {baud} baud")


def measure(baud: int, seconds: float, error_rate: float = 0.0, seed: int = 1) -> dict:
    with SimBus(nodes=6, seed=seed) as sim:
        _settle(sim, baud)
        for pair in ("forward", "return"):
            sim.set_byte_error_rate(pair, error_rate)
        before = sim.bus_stats()
        cpu = time.process_time()
        steps = round(seconds / 0.01)
        for _ in range(steps):
            sim.advance(0.01)
            sim.host_read()  # the host keeps up, as a real one does
        cpu = time.process_time() - cpu
        after = sim.bus_stats()
    cycles = after.cycles - before.cycles
    fwd = (after.forward_bytes - before.forward_bytes) / cycles
    ret = (after.return_bytes - before.return_bytes) / cycles
    rate = cycles / seconds
    limit = (baud / 10) / max(fwd, ret)
    return {
        "cycles_per_s": round(rate, 1),
        "wire_limit_hz": round(limit, 1),
        "ratio": round(rate / limit, 4),
        "forward_bytes_per_cycle": round(fwd, 1),
        "return_bytes_per_cycle": round(ret, 1),
        "complete_fraction": round((after.complete_cycles - before.complete_cycles) / cycles, 4),
        "corrupted_reports_accepted": after.corrupted_reports_accepted,
        "collisions": after.collisions - before.collisions,
        "sim_speed_x_realtime": round(seconds / cpu, 2),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=2.0, help="virtual seconds measured per case (default: %(default)s)")
    args = parser.parse_args()
    results = {}
    for baud in BAUDS:
        r = measure(baud, args.seconds)
        results[f"{baud // 1000}k"] = r
        print(f"{baud / 1e6:g} Mbaud: {r['cycles_per_s']:.0f} cycles/s, wire limit {r['wire_limit_hz']:.0f} Hz "
              f"(ratio {r['ratio']:.3f}; {r['forward_bytes_per_cycle']:.0f} B forward, "
              f"{r['return_bytes_per_cycle']:.0f} B return per cycle)")
    noisy = measure(2_000_000, args.seconds, error_rate=1e-3)
    print(f"2 Mbaud, byte error rate 1e-3: {noisy['cycles_per_s']:.0f} cycles/s, "
          f"{noisy['complete_fraction']:.1%} complete, {noisy['corrupted_reports_accepted']} corrupted reports accepted")
    print(json.dumps({
        "bench": "bus_cycle",
        "nodes": 6,
        "virtual_seconds_per_case": args.seconds,
        "by_baud": results,
        "errors_1e-3_at_2M": noisy,
        "paper_bus_hz": 10,
        "speedup_vs_paper_at_2M": round(results["2000k"]["cycles_per_s"] / 10, 1),
    }))


if __name__ == "__main__":
    main()
