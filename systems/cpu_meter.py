"""A measuring instrument for the controller's CPU time, per stage and simulated time.

Systems given a :class:`CpuMeter` add the thread CPU time (``time.thread_time``) of their work to
it, tagged with a stage name and the context time. It holds measurements, not state: nothing a
system computes depends on it, so a context copied, rewound or rerun behaves the same whether a
meter is attached or not. Benchmarks attribute the samples to camera frames and decisions.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np


class CpuMeter:
    """Lists of (time s, CPU s) per stage."""

    def __init__(self) -> None:
        self.samples: dict[str, list[tuple[float, float]]] = defaultdict(list)

    def add(self, stage: str, t: float, cpu_s: float) -> None:
        self.samples[stage].append((float(t), float(cpu_s)))

    def clear(self) -> None:
        self.samples.clear()

    def per_bin(self, stages: tuple[str, ...], edges: np.ndarray) -> np.ndarray:
        """Summed CPU time (s) of ``stages`` in each interval [edges[i], edges[i + 1])."""
        total = np.zeros(max(len(edges) - 1, 0))
        for stage in stages:
            data = np.asarray(self.samples.get(stage, []), dtype=float).reshape(-1, 2)
            if data.size == 0 or total.size == 0:
                continue
            idx = np.searchsorted(edges, data[:, 0] + 1e-12, side="right") - 1
            ok = (idx >= 0) & (idx < total.size)
            np.add.at(total, idx[ok], data[ok, 1])
        return total

    def values(self, stage: str) -> np.ndarray:
        """The CPU times (s) recorded for ``stage``."""
        return np.asarray([c for _, c in self.samples.get(stage, [])], dtype=float)


__all__ = ["CpuMeter"]
