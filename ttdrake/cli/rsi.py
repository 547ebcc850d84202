"""``ttdrake rsi-emulator``: run the KUKA RSI controller emulator on the network.

    ttdrake rsi-emulator                         # sends to 127.0.0.1:49152 until Ctrl-C
    ttdrake rsi-emulator --duration 10 --driver-port 49152 --timeout-cycles 100
    ttdrake rsi-emulator --cycle-ms 12 --ipoc-increment 1 --delay-rule cumulative
    ttdrake rsi-emulator --type-attribute TYPE --no-aspos --resend-ipoc --lockstep

The controller variants it plays (each seen on some controller, RSI configuration or public
simulator): 4 or 12 ms cycles; IPOC growing by the cycle in ms or by 1; Delay counting consecutive
or cumulative late cycles; the root's type attribute spelled ``Type`` or ``TYPE``; ASPos left out;
re-sending the same IPOC after a missing reply; lock-step (the next datagram is sent when the
reply has come, for a lock-step driver).

It runs until Ctrl-C (or ``--duration``). When RSI ends (the timeout rule, a limit violation or a
Stop from the driver) it restarts RSI after ``--restart-delay`` seconds from the pose where the
axes stopped, as an operator re-running the KRL program would; ``--once`` exits instead. It prints
a status line every second (cycles, late cycles, Delay, the axis set points in degrees) and a
summary per RSI session; the exit status is 1 when the last session ended by the timeout rule or a
limit violation, else 0.
"""

from __future__ import annotations

import argparse
import threading
import time

import numpy as np

from ttdrake.kinematics.kr6 import Q_READY  # the RSI start pose (hardware.rsi_emulator)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``rsi-emulator`` subcommand."""
    p = subparsers.add_parser(
        "rsi-emulator",
        help="run a KUKA RSI controller emulator (sends <Rob> every cycle)",
        description=__doc__.splitlines()[0],
    )
    p.add_argument("--driver-host", default="127.0.0.1", help="address of the RSI driver (PC)")
    p.add_argument("--driver-port", type=int, default=49152, help="UDP port of the RSI driver")
    p.add_argument("--bind-host", default="127.0.0.1", help="the emulator's own address")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    p.add_argument("--cycle-ms", type=float, default=4.0, help="interpolation cycle (ms)")
    p.add_argument(
        "--timeout-cycles", type=int, default=100, help="consecutive late cycles that end RSI"
    )
    p.add_argument(
        "--start-deg",
        type=float,
        nargs=6,
        default=np.rad2deg(Q_READY).tolist(),
        metavar=("A1", "A2", "A3", "A4", "A5", "A6"),
        help="axis angles at RSI start (deg; default: the ready pose)",
    )
    p.add_argument("--window-deg", type=float, default=90.0, help="correction limit +- (deg)")
    p.add_argument("--sen-type", default="ImFree", help="expected Type of <Sen> replies")
    p.add_argument(
        "--ipoc-increment",
        type=int,
        default=None,
        help="IPOC growth per cycle (default: the cycle in ms)",
    )
    p.add_argument(
        "--delay-rule",
        choices=("consecutive", "cumulative"),
        default="consecutive",
        help="what Delay counts: late cycles in a row, or all late cycles so far",
    )
    p.add_argument(
        "--type-attribute", choices=("Type", "TYPE"), default="Type", help="<Rob> type spelling"
    )
    p.add_argument("--no-aspos", action="store_true", help="do not send ASPos")
    p.add_argument(
        "--resend-ipoc", action="store_true", help="re-send the same IPOC after a missing reply"
    )
    p.add_argument(
        "--lockstep",
        action="store_true",
        help="send the next datagram when the reply has come (for a lock-step driver)",
    )
    p.add_argument("--quiet", action="store_true", help="no status lines")
    p.add_argument("--once", action="store_true", help="exit when RSI ends instead of restarting")
    p.add_argument(
        "--restart-delay", type=float, default=2.0, help="pause before restarting RSI (s)"
    )
    p.set_defaults(func=run)


def _run_session(args: argparse.Namespace, config, t_end: float | None):
    from ttdrake.hardware.rsi_emulator import RsiEmulator

    emulator = RsiEmulator(config)
    print(
        f"RSI session on {emulator.address[0]}:{emulator.address[1]} -> "
        f"{args.driver_host}:{args.driver_port}, cycle {args.cycle_ms:g} ms, "
        f"timeout {args.timeout_cycles} cycles (Ctrl-C to stop)",
        flush=True,
    )
    done = threading.Event()
    result = {}
    duration = None if t_end is None else max(t_end - time.monotonic(), 0.0)

    def loop() -> None:
        result["report"] = emulator.run(duration)
        done.set()

    thread = threading.Thread(target=loop, name="rsi-emulator", daemon=True)
    thread.start()
    try:
        while not done.wait(1.0):
            if not args.quiet:
                r = emulator.snapshot()
                q = np.rad2deg(r.q_setpoint_last or config.q_start)
                print(
                    f"cycles {r.cycles:7d}  timely {r.timely:7d}  late {r.late:5d}  "
                    f"max Delay {r.max_consecutive_late:3d}  ASPos "
                    + " ".join(f"{v:8.3f}" for v in q),
                    flush=True,
                )
    except KeyboardInterrupt:
        emulator.stop()
        done.wait(2.0)
        return result.get("report") or emulator.snapshot(), True
    return result.get("report") or emulator.snapshot(), False


def run(args: argparse.Namespace) -> int:
    """Run RSI sessions until Ctrl-C or ``--duration``; restart RSI after it ends unless
    ``--once`` (as an operator re-running the KRL program would)."""
    from ttdrake.hardware.rsi_emulator import EmulatorConfig

    config = EmulatorConfig(
        driver_host=args.driver_host,
        driver_port=args.driver_port,
        bind_host=args.bind_host,
        cycle_s=args.cycle_ms / 1000.0,
        timeout_cycles=args.timeout_cycles,
        q_start=np.deg2rad(args.start_deg).tolist(),
        correction_window_rad=float(np.deg2rad(args.window_deg)),
        sen_type=args.sen_type,
        ipoc_increment=args.ipoc_increment,
        delay_rule=args.delay_rule,
        type_attribute=args.type_attribute,
        send_aspos=not args.no_aspos,
        resend_ipoc=args.resend_ipoc,
        lockstep=args.lockstep,
        history_cycles=1,
    )
    t_end = None if args.duration is None else time.monotonic() + args.duration
    status = 0
    while True:
        report, interrupted = _run_session(args, config, t_end)
        print(
            f"RSI ended: {report.ended}; cycles {report.cycles}, late {report.late}, "
            f"max consecutive late {report.max_consecutive_late}, "
            f"limit violations {report.limit_violations}, "
            f"acceleration steps {report.accel_violations}",
            flush=True,
        )
        status = 1 if report.ended in ("timeout", "limit") else 0
        if interrupted or args.once or (t_end is not None and time.monotonic() >= t_end):
            return status
        # A restarted RSI begins where the axes stopped.
        config.q_start = report.q_setpoint_last or config.q_start
        increment = args.ipoc_increment or max(1, int(round(args.cycle_ms)))
        config.ipoc_start += report.cycles * increment + 1000
        try:
            time.sleep(args.restart_delay)
        except KeyboardInterrupt:
            return status
