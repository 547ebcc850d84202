"""ttdrake: a Drake-based table-tennis robot stack after Tebbe et al., ICRA 2021.

Pure logic lives in this package (physics, learning, estimation, kinematics, scenarios);
Drake LeafSystems are in ``ttdrake.systems``, hardware drivers in ``ttdrake.hardware`` and
robot/scene models in ``ttdrake.models``. Units are SI throughout (m, s, rad).

numba's on-disk cache (``cache=True``) checks only the file that defines a compiled function, not
the files it calls into, so an edited ``flight_kernels.py`` or ``engine.py`` would leave stale
copies compiled into the EKF's, the hit prediction's and the cameras' kernels. This package keys
numba's cache folder on the sources of every module that compiles kernels
(:data:`NUMBA_SOURCES`): any edit to one of them starts a fresh folder, so nothing stale is
loaded. The folder is ``$NUMBA_CACHE_DIR/<key>`` when that variable is set, else
``~/.cache/ttdrake/numba/<key>``.
"""

import hashlib
import os
import sys
from pathlib import Path

__version__ = "0.1.0"

_HERE = Path(__file__).resolve().parent
#: every module that compiles numba kernels with cache=True (tests check the list is complete)
NUMBA_SOURCES = (
    "estimation/camera_kernels.py",
    "estimation/detection_kernels.py",
    "estimation/ekf_kernels.py",
    "estimation/flight_kernels.py",
    "estimation/hit_kernels.py",
    "estimation/spin_kernels.py",
    "kinematics/collision.py",
    "kinematics/trajectory.py",
    "physics/engine.py",
)


_BASE_VAR = "TTDRAKE_NUMBA_CACHE_BASE"  # the folder the keyed ones go in, once keyed


def _cache_key() -> str:
    digest = hashlib.sha256()
    for name in NUMBA_SOURCES:
        digest.update(name.encode())
        digest.update((_HERE / name).read_bytes())
    return digest.hexdigest()[:16]


def numba_cache_dir() -> Path:
    """The cache folder keyed on the kernel modules' sources (see the module docstring)."""
    base = os.environ.get(_BASE_VAR) or os.environ.get("NUMBA_CACHE_DIR")
    root = Path(base) if base else Path.home() / ".cache" / "ttdrake" / "numba"
    return root / _cache_key()


def _key_numba_cache() -> None:
    folder = numba_cache_dir()
    os.environ[_BASE_VAR] = str(folder.parent)  # a child process keys within the same base
    os.environ["NUMBA_CACHE_DIR"] = str(folder)  # read by numba when it is imported
    if "numba" in sys.modules:  # imported before ttdrake: set its config directly
        sys.modules["numba"].config.CACHE_DIR = str(folder)


_key_numba_cache()
