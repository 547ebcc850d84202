"""Known latencies of the hardware loop (cameras and the RSI command path).

The dataclass lives in :mod:`ttdrake.config.latency` (the library and the scenario schema use it
without importing the hardware package); this module keeps the hardware's import path.
"""

from ttdrake.config.latency import SIM_LATENCY, LatencyConfig, sim_latency

__all__ = ["SIM_LATENCY", "LatencyConfig", "sim_latency"]
