"""The notebooks: stored with outputs cleared, executed here in their short mode
(``TTDRAKE_NOTEBOOK_SHORT=1``, files into a temporary ``TTDRAKE_NOTEBOOK_OUT``), each on a kernel
that runs this very interpreter (the project's venv), which a first cell checks from inside.

The kernel: a kernelspec written into a temporary folder whose argv starts with
``sys.executable``, found by a ``KernelSpecManager`` that searches that folder only, handed to
nbclient with its ``AsyncKernelManager``: no installed kernelspec and no ``PATH`` lookup of
``python`` can substitute another interpreter.
"""

from __future__ import annotations

import json
import re
import sys
import warnings
from pathlib import Path

import nbformat
import numpy as np
import pytest
from jupyter_client.kernelspec import KernelSpecManager
from jupyter_client.manager import AsyncKernelManager
from nbclient import NotebookClient

sys.path.insert(0, str(Path(__file__).parent / "systems"))
from meshcat_html import animation  # noqa: E402  (a test helper, not a package)

NOTEBOOK_DIR = Path(__file__).resolve().parents[1] / "notebooks"
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("*.ipynb"))
KERNEL = "ttdrake-tests"
RACKET = "/drake/visualizer/racket/racket"


@pytest.fixture(scope="module")
def kernel_dir(tmp_path_factory) -> Path:
    kernels = tmp_path_factory.mktemp("kernels")
    spec = kernels / KERNEL
    spec.mkdir()
    argv = [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"]
    spec.joinpath("kernel.json").write_text(
        json.dumps({"argv": argv, "display_name": "ttdrake tests", "language": "python"})
    )
    return kernels


def _text(nb) -> str:
    out = []
    for cell in nb.cells:
        for o in cell.get("outputs", []):
            out.append(o.get("text", ""))
            out.append(o.get("data", {}).get("text/plain", ""))
    return "".join(out)


def _images(nb) -> int:
    return sum("image/png" in o.get("data", {}) for c in nb.cells for o in c.get("outputs", []))


def _check_stroke(nb, out: Path) -> None:
    text = _text(nb)
    assert re.search(r"ball 1: (returned|hit|missed)", text)
    assert re.search(r"\d+ decisions, \d+ plans", text)
    anim = animation((out / "01_closed_loop_stroke" / "stroke.html").read_text())
    assert len(anim[RACKET]["position"]) > 30  # the recorded ball, frame by frame
    assert _images(nb) == 1  # the joints, measured and planned


def _check_learning(nb, out: Path) -> None:
    run = out / "02_learn_online"
    lines = (run / "episodes.jsonl").read_text().splitlines()
    assert len(lines) == 3  # the short mode's balls
    summary = json.loads((run / "summary.json").read_text())
    assert summary["episodes"] == 3
    text = _text(nb)
    assert f"mean goal error {summary['last50_error_mm']:.1f} mm" in text
    assert re.search(r"closed loop \d+ mm, one-step \d+ mm", text)
    assert _images(nb) == 1  # the learning curve


def _check_recording(nb, out: Path) -> None:
    run = out / "03_record_strokes"
    text = _text(nb)
    assert re.search(r"ball 1: ", text) and re.search(r"ball 2: ", text)
    recorded = animation((run / "strokes.html").read_text())
    replayed = animation((run / "last_ball.html").read_text())
    with np.load(run / "traces" / "episode_0002.npz") as trace:
        assert len(replayed[RACKET]["position"]) == len(trace["arm_q"])
    assert len(recorded[RACKET]["position"]) > len(replayed[RACKET]["position"]) / 4


def _check_hardware(nb, out: Path) -> None:
    text = _text(nb)
    error_mm = float(re.search(r"racket ([0-9.]+) mm from the planned hit pose", text)[1])
    assert error_mm < 5.0
    assert re.search(r"guard: 0 ramp cycles, 0 position and 0 speed clamps", text)
    assert "0 limit violations, 0 late cycles" in text
    assert (out / "04_hardware_emulator" / "hardware_ball.html").is_file()


CHECKS = {
    "01_closed_loop_stroke.ipynb": _check_stroke,
    "02_learn_online.ipynb": _check_learning,
    "03_record_strokes.ipynb": _check_recording,
    "04_hardware_emulator.ipynb": _check_hardware,
}


def test_every_notebook_is_checked():
    assert sorted(p.name for p in NOTEBOOKS) == sorted(CHECKS)


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_runs_on_this_interpreter_and_is_stored_clean(
    path, kernel_dir, tmp_path, monkeypatch
):
    nb = nbformat.read(path, as_version=4)
    for cell in nb.cells:
        if cell.cell_type == "code":
            assert not cell.outputs and cell.execution_count is None, "store notebooks cleared"
    monkeypatch.setenv("TTDRAKE_NOTEBOOK_SHORT", "1")
    monkeypatch.setenv("TTDRAKE_NOTEBOOK_OUT", str(tmp_path))
    monkeypatch.delenv("MPLBACKEND", raising=False)  # the kernel's inline backend: PNG outputs
    probe = nbformat.v4.new_code_cell(
        f"import sys\nassert sys.executable == {sys.executable!r}, sys.executable\n"
        "print('kernel interpreter:', sys.executable)"
    )
    nb.cells.insert(0, probe)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an ignored option (traitlets) fails the test
        km = AsyncKernelManager(
            kernel_name=KERNEL,
            kernel_spec_manager=KernelSpecManager(kernel_dirs=[str(kernel_dir)]),
            transport="ipc",  # Unix sockets, private to this machine (no plain-text TCP)
            ip=str(tmp_path / "kernel"),
        )
        assert km.kernel_spec.argv[0] == sys.executable
        client = NotebookClient(
            nb, km=km, timeout=300, resources={"metadata": {"path": str(path.parent)}}
        )
    client.execute(cleanup_kc=True)
    assert nb.cells[0].outputs[0]["text"] == f"kernel interpreter: {sys.executable}\n"
    CHECKS[path.name](nb, tmp_path)
