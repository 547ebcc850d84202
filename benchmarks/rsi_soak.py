"""RSI soak test: the driver against the controller emulator on loopback, with fault injection.

    python benchmarks/rsi_soak.py                 # 150 000 cycles (10 min at 4 ms)
    python benchmarks/rsi_soak.py --cycles 5000   # a short run

The emulator runs in its own process (as a controller is its own machine), the driver in this
process with a command thread that plays a smooth joint trajectory at 250 Hz, as a diagram would.
A load process keeps a core busy. Faults are injected at seeded random cycles:

- on the controller side (emulator): dropped <Rob> and dropped <Sen>, duplicated and reordered
  datagrams, malformed (truncated) and NaN-bearing datagrams, oversized datagrams;
- on the command side (driver input): NaN commands, out-of-limit commands, stale commands
  (the command stream pauses mid-motion so the watchdog ramps the arm down);
- an emulator restart half way (a new RSI session).

It writes ``benchmarks/results/rsi_soak.json``. Every figure is measured in this run.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import sys
import threading
import time
from pathlib import Path

import numpy as np

from ttdrake.hardware.kr6_limits import KR6_LIMITS
from ttdrake.hardware.rsi_driver import RsiDriver, RsiDriverConfig
from ttdrake.hardware.rsi_emulator import (
    EMULATOR_FAULTS,
    RSI_START_Q,
    EmulatorConfig,
    EmulatorProcess,
)

CYCLE_S = 0.004
#: faults that make their own cycle late by construction (the datagram or reply never counts)
FORCED_LATE = ("drop_rob", "drop_sen", "malformed", "nan_field", "oversized")
COMMAND_FAULTS = ("nan_command", "out_of_limit_command", "stale_command")
RECOVERY_CYCLES = 50  #: a fault is recovered when timely replies resume within this many cycles


def _load(stop: mp.Event) -> None:
    """Keep one core busy until ``stop`` is set."""
    x = 0.0
    while not stop.is_set():
        for _ in range(100_000):
            x = x * 0.999 + 1.0


def _trajectory(t: float) -> np.ndarray:
    """A smooth joint trajectory (rad) around the RSI start pose, within speed and accel limits."""
    amp = np.array([0.5, 0.25, 0.4, 0.8, 0.6, 1.0])
    freq = np.array([0.4, 0.3, 0.5, 0.7, 0.6, 0.8])
    return RSI_START_Q + amp * np.sin(2.0 * np.pi * freq * t)


def _schedule(rng: np.random.Generator, cycles: int, kinds: tuple[str, ...], each: int) -> dict:
    """``each`` isolated cycles per kind, at least 200 cycles apart, away from the run's ends."""
    n = len(kinds) * each
    slots = np.sort(rng.choice(np.arange(1, max(cycles // 200 - 1, n + 2)), size=n, replace=False))
    order = rng.permutation(np.repeat(np.arange(len(kinds)), each))
    return {int(s * 200): kinds[i] for s, i in zip(slots, order, strict=True) if s * 200 < cycles}


class CommandPlayer(threading.Thread):
    """Feeds the trajectory to the driver at 250 Hz and injects command faults at given times."""

    def __init__(self, driver: RsiDriver, faults: dict[float, str], t0: float) -> None:
        super().__init__(name="command-player", daemon=True)
        self.driver = driver
        self.faults = sorted(faults.items())
        self.t0 = t0
        self.stop_event = threading.Event()
        self.injected: dict[str, int] = dict.fromkeys(COMMAND_FAULTS, 0)
        self.recovered: dict[str, int] = dict.fromkeys(COMMAND_FAULTS, 0)
        self._pending: list[tuple[float, str]] = []

    def run(self) -> None:
        k = 0
        fault_until = -1.0
        active = None
        while not self.stop_event.is_set():
            t_k = self.t0 + k * CYCLE_S
            wait = t_k - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            elif wait < -0.05:
                k += int(-wait / CYCLE_S)
                continue
            t = t_k - self.t0
            if self.faults and t >= self.faults[0][0]:
                _, active = self.faults.pop(0)
                self.injected[active] += 1
                fault_until = t + {"nan_command": 0.02, "out_of_limit_command": 0.1}.get(
                    active, 0.2
                )
            q = _trajectory(t)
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
        mode = self.driver.state().mode
        now = time.monotonic()
        keep = []
        for t_end, kind in self._pending:
            if mode == "tracking":
                self.recovered[kind] += 1
            elif now - t_end < 5.0:
                keep.append((t_end, kind))
        self._pending = keep


def _recovered(report, faults: dict[int, str]) -> dict[str, int]:
    ok: dict[str, int] = {}
    timely = report.timely_mask
    for cycle, kind in faults.items():
        window = timely[cycle + 1 : cycle + 1 + RECOVERY_CYCLES]
        if cycle < len(timely) and window.size and window.any():
            ok[kind] = ok.get(kind, 0) + 1
    return ok


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=150_000, help="total controller cycles")
    parser.add_argument("--faults-per-kind", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-load", action="store_true", help="do not start the load process")
    parser.add_argument("--no-realtime", action="store_true", help="do not ask for SCHED_FIFO")
    parser.add_argument(
        "--output",
        type=Path,
        default=Path(__file__).resolve().parent / "results" / "rsi_soak.json",
    )
    args = parser.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    prio = None if args.no_realtime else 50
    segments = [args.cycles // 2, args.cycles - args.cycles // 2]  # emulator restart between

    stop_load = mp.get_context("spawn").Event()
    load = None
    if not args.no_load:
        load = mp.get_context("spawn").Process(target=_load, args=(stop_load,), daemon=True)
        load.start()

    driver = RsiDriver(
        RsiDriverConfig(host="127.0.0.1", port=0, realtime_priority=prio, stop_timeout_s=3.0)
    ).start()
    port = driver.address[1]
    duration = args.cycles * CYCLE_S
    n_cmd = args.faults_per_kind * len(COMMAND_FAULTS)
    t_cmd = np.sort(rng.uniform(1.0, max(duration - 3.0, 2.0), size=n_cmd))
    cmd_kinds = rng.permutation(np.repeat(COMMAND_FAULTS, args.faults_per_kind))
    t_start = time.monotonic()
    player = CommandPlayer(driver, dict(zip(t_cmd.tolist(), cmd_kinds, strict=True)), t_start)
    player.start()

    reports = []
    emulator_faults: dict[str, dict[str, int]] = {
        k: {"injected": 0, "recovered": 0} for k in EMULATOR_FAULTS
    }
    restart = {"injected": 0, "recovered": 0}
    for i, n in enumerate(segments):
        faults = _schedule(rng, n, EMULATOR_FAULTS, max(1, args.faults_per_kind // 2))
        config = EmulatorConfig(
            driver_port=port,
            max_cycles=n,
            faults=faults,
            ipoc_start=1000 + 7_000_000 * i,
            realtime_priority=prio,
            history_cycles=n,
        )
        if i > 0:
            time.sleep(1.5)  # a restart of RSI on a controller takes seconds (KRL program)
        emulator = EmulatorProcess(config)
        report = emulator.join(n * CYCLE_S * 3 + 60.0)
        if report is None:
            report = emulator.stop()
        reports.append(report)
        for kind, count in report.faults_injected.items():
            emulator_faults[kind]["injected"] += count
        for kind, count in _recovered(report, faults).items():
            emulator_faults[kind]["recovered"] += count
        if i > 0:
            restart["injected"] += 1
            restart["recovered"] += int(report.timely > 0.9 * report.cycles)
    player.stop_event.set()
    player.join(2.0)
    stats = driver.stats()
    driver.close()
    if load is not None:
        stop_load.set()
        load.join(5.0)

    cycles = sum(r.cycles for r in reports)
    late = sum(r.late for r in reports)
    forced_late = sum(r.faults_injected.get(k, 0) for r in reports for k in FORCED_LATE)
    timeouts = sum(r.ended == "timeout" for r in reports)
    violations = sum(r.limit_violations for r in reports)
    lat = driver.latencies_ms()
    send_late = np.concatenate([r.send_lateness_s for r in reports]) * 1000.0
    rtt = np.concatenate([np.asarray(r.round_trip_ms) for r in reports])
    q_sent_ok = all(
        bool(np.all(r.q_setpoint >= KR6_LIMITS.q_min - 1e-6))
        and bool(np.all(r.q_setpoint <= KR6_LIMITS.q_max + 1e-6))
        for r in reports
    )
    no_end = all(r.ended in ("shutdown", "stop") for r in reports)
    within = violations == 0 and q_sent_ok and no_end
    faults_out: dict[str, dict] = {}
    for kind, d in emulator_faults.items():
        faults_out[kind] = {
            "injected": d["injected"],
            "within_limits": within,
            "recovered": d["injected"] > 0 and d["recovered"] == d["injected"] and no_end,
            "recovered_count": d["recovered"],
        }
    for kind in COMMAND_FAULTS:
        faults_out[kind] = {
            "injected": player.injected[kind],
            "within_limits": within,
            "recovered": player.injected[kind] > 0
            and player.recovered[kind] == player.injected[kind],
            "recovered_count": player.recovered[kind],
        }
    faults_out["emulator_restart"] = {
        "injected": restart["injected"],
        "within_limits": within,
        "recovered": restart["injected"] > 0 and restart["recovered"] == restart["injected"],
        "recovered_count": restart["recovered"],
    }
    result = {
        "cycles": cycles,
        "cycles_requested": args.cycles,
        "wall_s": time.monotonic() - t_start,
        "late_cycles": late,
        "late_fraction": (late - forced_late) / max(cycles, 1),
        "late_cycles_forced_by_faults": forced_late,
        "late_fraction_including_injected": late / max(cycles, 1),
        "max_consecutive_late": max(r.max_consecutive_late for r in reports),
        "reply_latency_ms_p50": float(np.percentile(lat, 50)),
        "reply_latency_ms_p99": float(np.percentile(lat, 99)),
        "reply_latency_ms_p999": float(np.percentile(lat, 99.9)),
        "reply_latency_ms_max": float(lat.max()),
        "round_trip_ms_p99": float(np.percentile(rtt, 99)) if rtt.size else None,
        "emulator_send_lateness_ms_p99": float(np.percentile(send_late, 99)),
        "emulator_send_lateness_ms_max": float(send_late.max()),
        "emulator_schedule_slips": sum(r.schedule_slips for r in reports),
        "rsi_timeouts": timeouts,
        "rsi_end_reasons": [r.ended for r in reports],
        "limit_violations": violations,
        "faults": faults_out,
        "driver": {
            "datagrams": stats.datagrams,
            "replies": stats.replies,
            "rejected": stats.rejected,
            "stale_datagrams": stats.stale_datagrams,
            "sessions": stats.sessions,
            "lost_events": stats.lost_events,
            "late_replies_over_one_cycle": stats.late_replies,
            "max_controller_delay": stats.max_controller_delay,
            "commands_rejected": stats.commands_rejected,
            "guard": stats.guard.__dict__,
        },
        "environment": {
            "cpus": os.cpu_count(),
            "load_process": not args.no_load,
            "realtime_priority_requested": prio,
            "emulator_realtime": all(r.realtime for r in reports),
            "python": sys.version.split()[0],
            "platform": platform.platform(),
        },
        "targets": {
            "rsi_timeouts": 0,
            "late_fraction_max": 0.001,
            "reply_latency_ms_p99_max": 1.0,
            "limit_violations": 0,
        },
    }
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps({k: v for k, v in result.items() if k not in ("faults", "driver")}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
