"""RSI soak: the driver against the controller emulator on loopback, measured against a floor.

    python benchmarks/rsi_soak.py                    # 150 000 driver cycles (+ as many floor)
    python benchmarks/rsi_soak.py --cycles 20000     # a short run
    python benchmarks/rsi_soak.py --no-realtime --gc on --in-process   # deployment options off

This VM's scheduling stalls any Python loop now and then (a lone SCHED_FIFO sleep loop too), so
the driver's timing is measured against a floor taken in the same run: the 30-line reference
responder (``rsi_reference_responder.py``: same interpreter, priority and socket options; it only
echoes IPOC with a zero correction) and the driver answer one emulator (its own process, as a
controller is its own machine) in alternating blocks of ``--block`` cycles, each block a fresh
RSI session. Faults go into the driver's blocks only:

- controller side (emulator): dropped <Rob> and <Sen>, duplicated datagrams (now answered twice
  with the same reply: the driver's repeated-IPOC rule), reordered, malformed (truncated),
  NaN-bearing and oversized datagrams;
- command side (driver input): NaN, out-of-limit and stale commands (the command stream pauses
  mid-motion so the watchdog ramps the arm down);
- every driver block is a new RSI session after the floor's (an emulator restart).

Late cycles are counted on the emulator (no valid reply before the 4 ms deadline), excluding the
cycles of the emulator-side faults and the :data:`FAULT_WINDOW` after each; the reply latency is
the kernel receive stamp to the sent reply, in each responder's own process. Violations (clamped
corrections, speed steps, acceleration steps) are counted by the emulator's controller model.

Deployment options (each on by default where permitted, so they can be compared): the driver in a
process of its own (``--in-process``: in the benchmark's, beside the coordinator), SCHED_FIFO for
the reply loops and the emulator (``--no-realtime``), mlockall (``--no-mlock``), the garbage
collector frozen at start or off in the driver's process (``--gc freeze|off|on``). Writes
``benchmarks/results/rsi_soak.json``; every figure is measured in this run.
"""

from __future__ import annotations

import argparse
import gc
import json
import multiprocessing as mp
import os
import platform
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from ttdrake.hardware.rsi_driver import RsiDriver, RsiDriverConfig
from ttdrake.hardware.rsi_emulator import (
    EMULATOR_FAULTS,
    RSI_START_Q,
    WITHHELD_FAULTS,
    EmulatorConfig,
    RsiEmulator,
)

CYCLE_S = 0.004
HERE = Path(__file__).resolve().parent
#: cycles after an emulator-side fault left out of the late count (the fault's own cycle and the
#: one the driver re-bases in)
FAULT_WINDOW = 3
COMMAND_FAULTS = ("nan_command", "out_of_limit_command", "stale_command")
FAULT_DURATION_S = {"nan_command": 0.02, "out_of_limit_command": 0.1, "stale_command": 0.2}
RECOVERY_CYCLES = 50  #: a fault is recovered when timely replies resume within this many cycles


def _load(stop) -> None:
    """Keep one core busy until ``stop`` is set."""
    x = 0.0
    while not stop.is_set():
        for _ in range(100_000):
            x = x * 0.999 + 1.0


def trajectory(t: float) -> np.ndarray:
    """A smooth joint trajectory (rad) around the RSI start pose, within speed and accel limits."""
    amp = np.array([0.5, 0.25, 0.4, 0.8, 0.6, 1.0])
    freq = np.array([0.4, 0.3, 0.5, 0.7, 0.6, 0.8])
    return RSI_START_Q + amp * np.sin(2.0 * np.pi * freq * t)


class CommandPlayer(threading.Thread):
    """Feeds the trajectory to the driver at 250 Hz, as a diagram would, and injects command
    faults at given times (postponed while no controller is connected)."""

    def __init__(self, driver: RsiDriver, faults: list[tuple[float, str]], t0: float) -> None:
        super().__init__(name="command-player", daemon=True)
        self.driver, self.faults, self.t0 = driver, sorted(faults), t0
        self.stop_event = threading.Event()
        self.injected = dict.fromkeys(COMMAND_FAULTS, 0)
        self.recovered = dict.fromkeys(COMMAND_FAULTS, 0)
        self._pending: list[tuple[float, str]] = []

    def run(self) -> None:
        k, fault_until, active = 0, -1.0, None
        while not self.stop_event.is_set():
            t_k = self.t0 + k * CYCLE_S
            wait = t_k - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            elif wait < -0.05:
                k += int(-wait / CYCLE_S)
                continue
            t = t_k - self.t0
            if self.faults and t >= self.faults[0][0] and self.driver.state().mode == "tracking":
                active = self.faults.pop(0)[1]
                self.injected[active] += 1
                fault_until = t + FAULT_DURATION_S[active]
            q = trajectory(t)
            if active is not None and t < fault_until:
                if active == "nan_command":
                    q = q.copy()
                    q[k % 6] = np.nan
                    self.driver.set_command(q, t_k)
                elif active == "out_of_limit_command":
                    self.driver.set_command(q + np.array([4.0, -4.0, 4.0, 4.0, -4.0, 8.0]), t_k)
                # stale_command: send nothing
            else:
                if active is not None:
                    self._pending.append((time.monotonic(), active))
                    active = None
                self.driver.set_command(q, t_k)
                self._check_recovery()
            k += 1

    def _check_recovery(self) -> None:
        if not self._pending:
            return
        tracking = self.driver.state().mode == "tracking"
        now = time.monotonic()
        keep = []
        for t_end, kind in self._pending:
            if tracking:
                self.recovered[kind] += 1
            elif now - t_end < 120.0:  # longer than a floor block (the driver idles then)
                keep.append((t_end, kind))
        self._pending = keep


def _driver_side(args: dict, conn) -> None:
    """The driver and its command player: started, port sent, run until told, results sent."""
    if args["gc"] == "off":
        gc.disable()
    config = RsiDriverConfig(
        host="127.0.0.1",
        port=0,
        realtime_priority=args["priority"],
        lock_memory=args["mlock"],
        freeze_gc=args["gc"] == "freeze",
        fault_log_dir=args["fault_log_dir"],
    )
    driver = RsiDriver(config).start()
    player = CommandPlayer(driver, args["command_faults"], time.monotonic() + 0.5)
    player.start()
    conn.send(driver.address[1])
    conn.recv()  # "stop"
    player.stop_event.set()
    player.join(2.0)
    stats = driver.stats()
    driver.close(1.0)
    conn.send(
        {
            "stats": stats,
            "latency_ms": driver.latencies_ms(),
            "cpu_us": driver.cpu_us_per_reply(),
            "injected": player.injected,
            "recovered": player.recovered,
        }
    )


def _emulator_side(configs: list[EmulatorConfig], queue) -> None:
    """One emulator process playing every block in turn."""
    for config in configs:
        queue.put(RsiEmulator(config).run())
    queue.put(None)


def _blocks(args, rng, driver_port: int, floor_port: int, prio) -> list[tuple[str, EmulatorConfig]]:
    n_driver = max(1, -(-args.cycles // args.block))
    # Spread faults_per_kind of each kind over the driver blocks, at least 200 cycles apart.
    kinds = np.repeat(np.arange(len(EMULATOR_FAULTS)), args.faults_per_kind)
    per_block = np.array_split(rng.permutation(kinds), n_driver)
    blocks = []
    for i in range(n_driver):
        n = min(args.block, args.cycles - i * args.block)
        slots = rng.choice(
            np.arange(1, max(n // 200, len(per_block[i]) + 1)), len(per_block[i]), replace=False
        )
        faults = {
            int(s) * 200: EMULATOR_FAULTS[k] for s, k in zip(slots, per_block[i], strict=True)
        }
        for name, port, f in (("floor", floor_port, {}), ("driver", driver_port, faults)):
            config = EmulatorConfig(
                driver_port=port,
                max_cycles=n,
                faults=f,
                ipoc_start=1000 + 10_000_000 * len(blocks),
                realtime_priority=prio,
                history_cycles=n,
            )
            blocks.append((name, config))
    return blocks


def _late(report, faults: dict[int, str]) -> tuple[int, int]:
    """(late cycles, cycles) outside the fault windows of one block."""
    keep = np.ones(report.cycles, bool)
    for cycle in faults:
        keep[cycle : cycle + FAULT_WINDOW] = False
    return int(np.sum(~report.timely_mask[keep])), int(np.sum(keep))


def _recovered(report, faults: dict[int, str]) -> dict[str, int]:
    ok: dict[str, int] = {}
    for cycle, kind in faults.items():
        window = report.timely_mask[cycle + 1 : cycle + 1 + RECOVERY_CYCLES]
        if window.size and window.any():
            ok[kind] = ok.get(kind, 0) + 1
    return ok


def _pct(values: np.ndarray, q: float) -> float | None:
    return float(np.percentile(values, q)) if len(values) else None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=150_000, help="driver cycles (as many floor)")
    parser.add_argument("--block", type=int, default=10_000, help="cycles per alternating block")
    parser.add_argument("--faults-per-kind", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-load", action="store_true", help="do not start the load process")
    parser.add_argument("--no-realtime", action="store_true", help="do not ask for SCHED_FIFO")
    parser.add_argument("--no-mlock", action="store_true", help="do not mlockall the driver")
    parser.add_argument("--gc", choices=("freeze", "off", "on"), default="freeze")
    parser.add_argument("--in-process", action="store_true", help="driver in this process")
    parser.add_argument("--output", type=Path, default=HERE / "results" / "rsi_soak.json")
    args = parser.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    prio = None if args.no_realtime else 50
    t_start = time.monotonic()
    load_avg_start = os.getloadavg()
    ctx = mp.get_context("spawn")
    stop_load = ctx.Event()
    load = None
    if not args.no_load:
        load = ctx.Process(target=_load, args=(stop_load,), daemon=True)
        load.start()
    tmp = Path(tempfile.mkdtemp(prefix="rsi_soak_"))
    floor_out = tmp / "floor_latency.npy"
    responder = subprocess.Popen(
        [sys.executable, str(HERE / "rsi_reference_responder.py"), str(floor_out), str(prio or 0)],
        stdout=subprocess.PIPE,
        text=True,
    )
    floor_port = int(responder.stdout.readline())
    duration = 2 * args.cycles * CYCLE_S
    n_cmd = args.faults_per_kind * len(COMMAND_FAULTS)
    t_cmd = np.sort(rng.uniform(1.0, max(duration - 5.0, 2.0), size=n_cmd))
    kinds = rng.permutation(np.repeat(COMMAND_FAULTS, args.faults_per_kind))
    side_args = {
        "priority": prio,
        "mlock": not args.no_mlock,
        "gc": args.gc,
        "fault_log_dir": str(tmp / "faults"),
        "command_faults": list(zip(t_cmd.tolist(), kinds.tolist(), strict=True)),
    }
    here, there = ctx.Pipe() if not args.in_process else mp.Pipe()
    if args.in_process:
        side = threading.Thread(target=_driver_side, args=(side_args, there), daemon=True)
    else:
        side = ctx.Process(target=_driver_side, args=(side_args, there), daemon=True)
    side.start()
    driver_port = here.recv()
    blocks = _blocks(args, rng, driver_port, floor_port, prio)
    queue = ctx.Queue()
    emulator = ctx.Process(target=_emulator_side, args=([c for _, c in blocks], queue))
    emulator.start()
    reports = []
    while (report := queue.get(timeout=len(blocks) * args.block * CYCLE_S * 3 + 120)) is not None:
        reports.append(report)
    emulator.join(10.0)
    here.send("stop")
    side_result = here.recv()
    side.join(5.0)
    responder.send_signal(2)  # SIGINT: it writes its latencies
    responder.wait(10.0)
    floor_latency_ms = np.load(floor_out) * 1000.0
    if load is not None:
        stop_load.set()
        load.join(5.0)

    drv = [(c, r) for (name, c), r in zip(blocks, reports, strict=True) if name == "driver"]
    flr = [r for (name, _), r in zip(blocks, reports, strict=True) if name == "floor"]
    late, counted = np.sum([_late(r, c.faults) for c, r in drv], axis=0)
    floor_late = sum(r.late for r in flr)
    floor_cycles = sum(r.cycles for r in flr)
    cycles = sum(r.cycles for _, r in drv)
    forced = sum(
        r.faults_injected.get(k, 0) for _, r in drv for k in (*WITHHELD_FAULTS, "drop_sen")
    )
    accel_by_fault: dict[str, int] = {}  # acceleration steps in the fault windows, by fault
    for c, r in drv:
        for cycle, kind in c.faults.items():
            n = int(np.sum(r.violation_mask[cycle : cycle + FAULT_WINDOW] & 8 > 0))
            accel_by_fault[kind] = accel_by_fault.get(kind, 0) + n
    lat = side_result["latency_ms"]
    stats = side_result["stats"]
    timeouts = sum(r.ended == "timeout" for _, r in drv)
    ended_ok = all(r.ended == "shutdown" for _, r in drv)
    faults_out: dict[str, dict] = {}
    injected = {k: 0 for k in EMULATOR_FAULTS}
    recovered = {k: 0 for k in EMULATOR_FAULTS}
    for c, r in drv:
        for kind, n in r.faults_injected.items():
            injected[kind] += n
        for kind, n in _recovered(r, c.faults).items():
            recovered[kind] += n
    clean = bool(timeouts == 0 and all(r.limit_violations == 0 for _, r in drv))
    for kind in EMULATOR_FAULTS:
        ok = bool(injected[kind] > 0 and recovered[kind] == injected[kind] and ended_ok)
        faults_out[kind] = {"injected": injected[kind], "within_limits": clean, "recovered": ok}
        faults_out[kind]["recovered_count"] = recovered[kind]
    for kind in COMMAND_FAULTS:
        n_in, n_ok = side_result["injected"][kind], side_result["recovered"][kind]
        faults_out[kind] = {"injected": n_in, "within_limits": clean, "recovered": n_in == n_ok}
        faults_out[kind]["recovered_count"] = n_ok
    restarts = len(drv)
    restarted = int(sum(r.timely > 0.9 * r.cycles for _, r in drv))
    faults_out["emulator_restart"] = {
        "injected": restarts,
        "within_limits": clean,
        "recovered": bool(restarted == restarts),
        "recovered_count": restarted,
    }
    late_fraction = late / max(counted, 1)
    floor_late_fraction = floor_late / max(floor_cycles, 1)
    p99, floor_p99 = _pct(lat, 99), _pct(floor_latency_ms, 99)
    violations = sum(r.limit_violations for _, r in drv)
    speed = sum(r.speed_violations for _, r in drv)
    accel = sum(r.accel_violations for _, r in drv)
    result = {
        "cycles": cycles,
        "cycles_requested": args.cycles,
        "floor_cycles": floor_cycles,
        "wall_s": time.monotonic() - t_start,
        "rsi_timeouts": timeouts,
        "late_fraction": late_fraction,
        "floor_late_fraction": floor_late_fraction,
        "reply_latency_ms_p99": p99,
        "floor_reply_latency_ms_p99": floor_p99,
        "limit_violations": violations,
        "speed_violations": speed,
        "accel_violations": accel,
        "accel_violations_in_fault_windows": accel_by_fault,
        "driver_cpu_us_per_reply_median": float(np.median(side_result["cpu_us"])),
        "late_cycles": int(late),
        "late_cycles_counted_over": int(counted),
        "late_cycles_forced_by_faults": forced,
        "late_fraction_including_faults": sum(r.late for _, r in drv) / max(cycles, 1),
        "floor_late_cycles": floor_late,
        "max_consecutive_late": max(r.max_consecutive_late for _, r in drv),
        "reply_latency_ms_p50": _pct(lat, 50),
        "reply_latency_ms_p999": _pct(lat, 99.9),
        "reply_latency_ms_max": float(np.max(lat)) if len(lat) else None,
        "floor_reply_latency_ms_p50": _pct(floor_latency_ms, 50),
        "floor_reply_latency_ms_p999": _pct(floor_latency_ms, 99.9),
        "floor_reply_latency_ms_max": float(np.max(floor_latency_ms)),
        "emulator_schedule_slips": {
            "driver_blocks": sum(r.schedule_slips for _, r in drv),
            "floor_blocks": sum(r.schedule_slips for r in flr),
        },
        "rsi_end_reasons": sorted({r.ended for r in reports}),
        "faults": faults_out,
        "driver": {
            "datagrams": stats.datagrams,
            "replies": stats.replies,
            "rejected": stats.rejected,
            "repeated_ipoc": stats.repeated_ipoc,
            "missed_replies": stats.missed_replies,
            "sessions": stats.sessions,
            "lost_events": stats.lost_events,
            "late_replies_over_one_cycle": stats.late_replies,
            "max_controller_delay": stats.max_controller_delay,
            "commands_rejected": stats.commands_rejected,
            "fault_dumps": stats.fault_dumps,
            "guard": stats.guard.__dict__,
        },
        "environment": {
            "cpus": os.cpu_count(),
            "load_average_1_5_15_start": list(load_avg_start),
            "load_average_1_5_15_end": list(os.getloadavg()),
            "load_process": not args.no_load,
            "block_cycles": args.block,
            "realtime_priority": prio,
            "emulator_realtime": all(r.realtime for r in reports),
            "driver_process": "benchmark process" if args.in_process else "own process",
            "mlockall": not args.no_mlock,
            "gc": args.gc,
            "python": sys.version.split()[0],
            "platform": platform.platform(),
        },
        "targets": {
            "late_fraction_max": 1.5 * floor_late_fraction,
            "reply_latency_ms_p99_max": None if floor_p99 is None else floor_p99 + 0.5,
            "rsi_timeouts": 0,
            "limit_violations": 0,
            "speed_violations": 0,
            "accel_violations": 0,
        },
    }
    result["targets_met"] = {
        "late_fraction": bool(late_fraction <= 1.5 * floor_late_fraction),
        "reply_latency_ms_p99": bool(p99 is not None and p99 <= floor_p99 + 0.5),
        "rsi_timeouts": bool(timeouts == 0),
        "limit_violations": bool(violations == 0),
        "speed_violations": bool(speed == 0),
        "accel_violations": bool(accel == 0),
    }
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(result, indent=2) + "\n")
    skip = ("faults", "driver", "environment")
    print(json.dumps({k: v for k, v in result.items() if k not in skip}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
