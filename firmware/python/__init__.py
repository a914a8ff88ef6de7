"""Python side of the firmware: the native simulated bus (ctypes) and its pseudo-terminal link (the
`panovine firmware-sim` command, in the app ring, runs them).

The simulation runs the real lead and local firmware logic (firmware/lib/panovine_node, compiled for the
host) on a virtual-time RS-485 model; nothing happens between calls. It is built on demand with CMake into
build/firmware-native/ (make rebuilds only what changed), so neither tests nor users run cmake by hand.

In-process use (e.g. a physics simulator)::

    from panovine.firmware import SimBus
    from panovine import protocol

    with SimBus(nodes=6, seed=1) as sim:            # unit k boots with bus address k
        sim.host_write(protocol.encode(protocol.Hello(nonce=7)))
        sim.advance(0.05)                           # 50 ms of virtual time
        packets = protocol.FrameDecoder().feed(sim.host_read())   # HELLO_REPLY, BUS_SNAPSHOTs, LOGs

Time: ``advance(seconds)``, ``now`` (virtual seconds).
Host link (the lead's USB serial): ``host_write(bytes)``, ``host_read() -> bytes`` (everything sent since).
Plant hooks: ``motor_output(unit, channel) -> MotorOutput`` (asleep / reverse / duty 0..1, ``signed_duty``,
``stopped``), ``motor_outputs()``, ``set_encoder_volts(unit, channel, volts)`` (0..3.3 V is one turn; turns
that unit's built-in plant off), ``set_builtin_plant(unit, on)`` (motor -> shaft -> encoder voltage, on by
default; ``node_info(unit).shaft_angle``), ``set_imu_quaternion(unit, w, x, y, z)``,
``set_pressure_feedback_volts(v)``, ``pressure_setpoint_volts``.
Faults: ``set_byte_error_rate(pair, p)`` and ``set_drop_rate(pair, p)`` with pair 'forward' (lead -> locals)
or 'return' (locals -> lead), ``set_power(unit, on)``, ``set_mute(unit, on)`` (never answers),
``set_stuck_driver(unit, on)`` (drives the return pair all the time), ``set_hang(unit, on)`` (the firmware
stops; the watchdog resets it), ``set_imu_present(unit, on)``.
Counters: ``bus_stats() -> BusStats`` (bytes per pair, corrupted/dropped, ``collisions``, ``max_drivers``,
reports accepted, ``corrupted_reports_accepted``, ``cycles``, ``complete_cycles``) and
``node_info(unit) -> NodeInfo`` (address, status bits, reset cause, boots, baud, encoders, duty, the node's
own receive counters).
Another packet spec: ``SimBus(protocol_include=DIR)`` builds a firmware from DIR/panovine_protocol.h
(``build_native(protocol_include=DIR)``); ``sim.schema_hash`` says which spec it speaks.

Behind a pseudo-terminal (the unchanged host library connects with pyserial)::

    with SimBus() as sim, PtyLink(sim, "/tmp/panovine-lead") as link:
        run(link, realtime=True, stop=threading.Event())  # or: panovine firmware-sim --link /tmp/panovine-lead
"""

from .native import (  # noqa: F401  (the public API)
    BusStats,
    MotorOutput,
    NativeBuildError,
    NodeInfo,
    SimBus,
    build_native,
    default_build_dir,
)
from .pty_link import PtyLink, run  # noqa: F401
