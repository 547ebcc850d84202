"""Soak floor: echo IPOC, AK 0; driver's priority/socket options. ARGS: OUT.npy PRIO (0: none)."""

import contextlib
import os
import socket
import sys
import time

import numpy as np

from ttdrake.hardware.udp import enable_rx_timestamps, recv_timestamped

AK = b'<Sen Type="ImFree"><AK' + b"".join(b' A%d="0.0000"' % i for i in range(1, 7)) + b"/>"
if int(sys.argv[2]) > 0:
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(sys.argv[2])))
sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
sock.bind(("127.0.0.1", 0))
sock.settimeout(0.01)
enable_rx_timestamps(sock)
print(sock.getsockname()[1], flush=True)
latency, n = np.zeros(1 << 21), 0
try:
    while True:
        with contextlib.suppress(TimeoutError):  # the driver's 10 ms receive timeout: idle
            data, addr, t_rx = recv_timestamped(sock, 2048)
            ipoc = data.partition(b"<IPOC>")[2].partition(b"</IPOC>")[0]
            sock.sendto(AK + b"<IPOC>" + ipoc + b"</IPOC></Sen>", addr)
            latency[n % latency.size], n = time.monotonic() - t_rx, n + 1
except KeyboardInterrupt:
    np.save(sys.argv[1], latency[: min(n, latency.size)])
