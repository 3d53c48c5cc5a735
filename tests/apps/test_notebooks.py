"""The example notebooks (examples/*.ipynb): stored without outputs, and they run from top to bottom.

Each notebook is executed with nbclient in a fresh IPython kernel (the ``python3`` kernel of the
interpreter running the tests), from the ``examples/`` folder, as a reader would run it. Any cell
that raises fails the test; so does anything written to stderr (warnings included), which a reader
would see as noise. The parts that need the DiLiGenT data run when it is beside the checkout.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
NOTEBOOKS = sorted(EXAMPLES.glob("*.ipynb"))


def test_there_are_example_notebooks():
    assert "quickstart.ipynb" in [p.name for p in NOTEBOOKS]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_is_stored_without_outputs(path):
    import nbformat

    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    for k, cell in enumerate(nb.cells):
        if cell.cell_type == "code":
            assert cell.outputs == [] and cell.execution_count is None, (
                f"{path.name} cell {k} holds outputs; clear them before committing "
                "(jupyter nbconvert --clear-output --inplace)")


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_runs(path, monkeypatch):
    import nbformat
    from nbclient import NotebookClient

    nb = nbformat.read(path, as_version=4)
    # the kernel (a child process) imports this checkout's rgbnwarp, whatever is installed
    src = str(Path(__file__).resolve().parents[2] / "src")
    env_path = os.environ.get("PYTHONPATH")
    monkeypatch.setenv("PYTHONPATH", src + (os.pathsep + env_path if env_path else ""))
    # no per-cell time limit (nbclient's default is 30 s): a slow machine is not a failure
    client = NotebookClient(nb, timeout=None, kernel_name="python3",
                            resources={"metadata": {"path": str(EXAMPLES)}})
    client.execute()
    noise = [(k, out.get("text", "")) for k, cell in enumerate(nb.cells) if cell.cell_type == "code"
             for out in cell.outputs if out.output_type == "stream" and out.name == "stderr"]
    assert noise == [], f"{path.name} wrote to stderr: {noise}"
    images = [out for cell in nb.cells if cell.cell_type == "code" for out in cell.outputs
              if "image/png" in out.get("data", {})]
    assert len(images) >= 8  # every output is looked at
