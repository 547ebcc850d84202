"""numba's cache is keyed on every kernel module's source (ttdrake/__init__.py): an edit to a
module that other kernels call into must not leave their stale compilations in use."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import ttdrake

PACKAGE = Path(ttdrake.__file__).resolve().parent


def test_every_module_that_compiles_kernels_is_in_the_key():
    compiling = {
        str(path.relative_to(PACKAGE))
        for path in PACKAGE.rglob("*.py")
        if re.search(r"njit\(|@jit|numba\.jit", path.read_text())
    }
    assert compiling == set(ttdrake.NUMBA_SOURCES)


def test_an_edit_to_a_called_module_moves_the_cache(tmp_path, monkeypatch):
    copy = tmp_path / "ttdrake"
    for name in ttdrake.NUMBA_SOURCES:
        (copy / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(PACKAGE / name, copy / name)
    monkeypatch.setattr(ttdrake, "_HERE", copy)
    before = ttdrake.numba_cache_dir()
    assert before == Path(os.environ["NUMBA_CACHE_DIR"])  # the folder numba uses here
    flight = copy / "estimation" / "flight_kernels.py"
    flight.write_text(flight.read_text() + "\n# an edit\n")
    assert ttdrake.numba_cache_dir() != before


def test_a_child_process_uses_the_same_folder():
    code = (
        "import ttdrake, numba, os; print(numba.config.CACHE_DIR); "
        "print(os.environ['NUMBA_CACHE_DIR'])"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout.split()
    assert out == [os.environ["NUMBA_CACHE_DIR"]] * 2
