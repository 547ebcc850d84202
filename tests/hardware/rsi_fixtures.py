"""Shared pieces of the RSI tests: a hand-driven controller, lock-step driver/emulator pairs.

Everything here is lock-step or ordered by the test itself, so no assertion depends on how the
machine schedules threads: a hand-driven controller sends a datagram and reads the reply it
causes; whether a datagram got *no* reply is checked after a later datagram's reply has come
(the driver answers datagrams in the order they arrived, so by then it has dealt with the
earlier one).
"""

from __future__ import annotations

import socket
from collections.abc import Callable

import numpy as np

from ttdrake.hardware.rsi_driver import DriverState, RsiDriver, RsiDriverConfig
from ttdrake.hardware.rsi_emulator import RSI_START_Q, EmulatorConfig, RsiEmulator
from ttdrake.hardware.rsi_messages import RobMessage, SenMessage, build_rob, parse_sen

CYCLE = 0.004
#: A command stamp far in the future: a lock-step driver never waits for a command, and the
#: command is never stale (for hand-driven controllers, whose virtual time the test does not feed).
FOREVER = 1e6


def rob(
    ipoc: int,
    q_actual: np.ndarray = RSI_START_Q,
    q_setpoint: np.ndarray | None = None,
    delay: int = 0,
    type_attribute: str = "Type",
    aspos: bool = True,
) -> bytes:
    """A <Rob> datagram; ASPos defaults to AIPos (the arm at rest), ``aspos=False`` leaves it
    out."""
    q_sp = (q_actual if q_setpoint is None else q_setpoint) if aspos else None
    return build_rob(
        RobMessage(
            ipoc=ipoc,
            q_actual=q_actual,
            q_setpoint=q_sp,
            delay=delay,
            type_attribute=type_attribute,
        )
    )


class HandController:
    """A hand-driven RSI controller on loopback: sends what the test says, reads the replies."""

    def __init__(self, driver_address: tuple[str, int]) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.driver_address = driver_address

    def send(self, data: bytes) -> None:
        self.sock.sendto(data, self.driver_address)

    def reply(self, timeout_s: float = 5.0) -> SenMessage | None:
        """The next reply, or None after ``timeout_s`` (only ever used as an upper bound)."""
        self.sock.settimeout(timeout_s)
        try:
            return parse_sen(self.sock.recvfrom(2048)[0])
        except TimeoutError:
            return None

    def exchange(self, data: bytes) -> SenMessage:
        """Send ``data`` and return its reply (which must come)."""
        self.send(data)
        sen = self.reply()
        assert sen is not None, "the driver did not answer"
        return sen

    def pending(self) -> list[bytes]:
        """Replies already waiting in the socket, without waiting for more."""
        self.sock.setblocking(False)
        out = []
        try:
            while True:
                out.append(self.sock.recvfrom(2048)[0])
        except BlockingIOError:
            return out
        finally:
            self.sock.setblocking(True)


def lockstep_driver(**config) -> RsiDriver:
    return RsiDriver(RsiDriverConfig(host="127.0.0.1", port=0, lockstep=True, **config)).start()


def lockstep_pair(
    driver_config: dict | None = None, **emulator_config
) -> tuple[RsiDriver, RsiEmulator]:
    """A lock-step driver and a lock-step emulator sending to it (started; they connect with
    the first command)."""
    driver = lockstep_driver(**(driver_config or {}))
    emulator_config.setdefault("history_cycles", 5000)
    config = EmulatorConfig(driver_port=driver.address[1], lockstep=True, **emulator_config)
    return driver, RsiEmulator(config).start()


def feed(
    driver: RsiDriver,
    command: np.ndarray | Callable[[float], np.ndarray],
    cycles: int,
    start: int = 0,
    cycle_s: float = CYCLE,
) -> DriverState:
    """Lock-step: command ``command`` (rad, or a function of t in s) in cycles start ..
    start + cycles - 1 (stamped k * cycle_s), each time waiting for that cycle's datagram;
    returns the state of the last one."""
    state = None
    for k in range(start, start + cycles):
        t = k * cycle_s
        driver.set_command(command(t) if callable(command) else command, t)
        state = driver.wait_for_time(t)
    assert state is not None
    return state


def smooth_motion(t: float) -> np.ndarray:
    """Around the start pose, within every limit (A6 up to 1.3 rad/s and 6.9 rad/s^2), at rest
    at t = 0 and from t = 1.2 s on."""
    s = min(max(t / 1.2, 0.0), 1.0)
    shape = 0.5 * (1.0 - np.cos(2.0 * np.pi * s))  # 0 -> 1 -> 0
    return RSI_START_Q + np.array([0.1, 0.05, 0.1, 0.3, 0.2, 0.5]) * shape
