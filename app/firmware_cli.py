"""`panovine firmware-sim`: the native firmware (lead + locals) on a simulated bus, behind a pty."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path

from panovine.app.arguments import CommandError, UsageError, number_arg, output_arg, positive_number, seed_arg

probability = number_arg(minimum=0, maximum=1)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.description = (
        "Run the lead and local firmware on a simulated RS-485 bus. The lead's USB serial is a pseudo-terminal "
        "(symlinked at --link) that the host library opens like the real robot's port."
    )
    parser.add_argument("--nodes", type=number_arg(whole=True, minimum=1, maximum=6), default=6,
                        help="local units on the bus, 1-6 (default: %(default)s)")
    parser.add_argument("--link", type=Path, required=True, help="path of the symlink to the pty, e.g. /tmp/panovine-lead")
    parser.add_argument("--fast", action="store_true", help="run as fast as possible instead of in real time")
    parser.add_argument("--duration", type=positive_number, help="stop after this many seconds of simulated time (default: run until Ctrl-C)")
    parser.add_argument("--seed", type=seed_arg, default=1, help="random seed of noise and fault injection (default: %(default)s)")
    parser.add_argument("--error-rate", type=probability, default=0.0, metavar="P",
                        help="probability of a corrupted byte on each RS-485 pair (default: %(default)s)")
    parser.add_argument("--drop-rate", type=probability, default=0.0, metavar="P",
                        help="probability of a lost byte on each RS-485 pair (default: %(default)s)")
    parser.add_argument("--quiet", action="store_true", help="print nothing but errors")
    parser.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from panovine.firmware.native import NativeBuildError, SimBus
    from panovine.firmware.pty_link import LinkInUse, PtyLink, run

    output_arg("--link", args.link)  # a symlink left there is replaced, unless a live simulation holds it
    try:
        sim = SimBus(nodes=args.nodes, seed=args.seed)
    except NativeBuildError as err:
        raise CommandError(str(err).splitlines()[0] + " (run with cmake and a C++17 compiler installed)") from None
    for pair in ("forward", "return"):
        sim.set_byte_error_rate(pair, args.error_rate)
        sim.set_drop_rate(pair, args.drop_rate)
    try:
        link = PtyLink(sim, args.link)
    except LinkInUse as err:
        sim.close()
        raise CommandError(f"--link {err}") from None
    except FileExistsError as err:
        sim.close()
        raise UsageError(f"--link {err}; remove it or choose another path") from None

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    mode = "as fast as possible" if args.fast else "in real time"
    if not args.quiet:
        print(f"firmware-sim: {args.nodes} nodes, schema 0x{sim.schema_hash:08X}, {link.device} linked at "
              f"{args.link}, running {mode}; Ctrl-C to stop", flush=True)
    progress = None
    if args.duration is not None and not args.quiet:
        from panovine.progress import progress_bar

        progress = progress_bar(total=args.duration, unit="sim s", bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} sim s")
    on_step = None if progress is None else (lambda done: progress.update(done - progress.n))
    try:
        run(link, realtime=not args.fast, stop=stop, duration_s=args.duration, on_step=on_step)
    except KeyboardInterrupt:
        pass
    finally:
        if progress is not None:
            progress.close()
        stats = sim.bus_stats()
        link.close()
        sim.close()
    if not args.quiet:
        print(f"firmware-sim: stopped after {stats.cycles} bus cycles, {stats.collisions} collisions", file=sys.stderr)
    return 0
