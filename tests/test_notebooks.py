"""Executes every notebook of notebooks/ top to bottom, in short mode (LBCS_SHORT_RUN=1).

The kernel is this interpreter (a kernelspec written into a temporary folder), whatever
kernels are installed and whatever ``python`` is on PATH. Needs nbclient, nbformat, ipykernel.
A notebook that draws the system diagram runs without Graphviz too, showing its source.
"""

import json
import os
import shutil
import sys
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")
from jupyter_client.kernelspec import KernelSpecManager
from jupyter_client.manager import KernelManager

NOTEBOOK_DIR = Path(__file__).resolve().parent.parent / "notebooks"
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("*.ipynb"))
EXPECTED = {"building_the_diagram", "lyapunov_function", "scenario1", "scenario2", "scenario3",
            "stability", "teams", "two_step_modes"}
KERNEL = "lbcs_drake_test"
#: The notebooks that draw the system diagram with Graphviz's ``dot`` (views.rendering).
DIAGRAM_NOTEBOOKS = [path for path in NOTEBOOKS if "rendering.svg_text" in path.read_text()]


@pytest.fixture(scope="module")
def kernel_specs(tmp_path_factory):
    """A KernelSpecManager that knows one kernel: ipykernel on sys.executable."""
    kernels = tmp_path_factory.mktemp("kernels")
    (kernels / KERNEL).mkdir()
    spec = {
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "lbcs-drake tests",
        "language": "python",
    }
    (kernels / KERNEL / "kernel.json").write_text(json.dumps(spec))
    return KernelSpecManager(kernel_dirs=[str(kernels)])


def test_every_notebook_is_here():
    assert EXPECTED <= {path.stem for path in NOTEBOOKS}


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda path: path.stem)
def test_notebook_is_committed_without_outputs(path):
    notebook = nbformat.read(path, as_version=4)
    nbformat.validate(notebook)
    for cell in notebook.cells:
        if cell.cell_type == "code":
            assert cell.outputs == [] and cell.execution_count is None, cell.source[:60]


def _execute(path, kernel_specs, monkeypatch):
    """The notebook executed in short mode by a kernel that inherits this environment."""
    monkeypatch.setenv("LBCS_SHORT_RUN", "1")
    monkeypatch.delenv("MPLBACKEND", raising=False)  # the kernel's inline backend shows figures
    notebook = nbformat.read(path, as_version=4)
    manager = KernelManager(kernel_name=KERNEL, kernel_spec_manager=kernel_specs)
    client = nbclient.NotebookClient(
        notebook,
        km=manager,
        timeout=300,
        resources={"metadata": {"path": str(NOTEBOOK_DIR)}},
    )
    client.execute()  # raises CellExecutionError, with the traceback, if a cell fails
    return notebook


def _outputs(notebook):
    return [output for cell in notebook.cells if cell.cell_type == "code"
            for output in cell.outputs]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda path: path.stem)
def test_notebook_runs_and_draws_its_figures(path, kernel_specs, monkeypatch):
    notebook = _execute(path, kernel_specs, monkeypatch)
    images = [output for output in _outputs(notebook) if "image/png" in output.get("data", {})]
    plotting_cells = [
        cell
        for cell in notebook.cells
        if cell.cell_type == "code" and "plotting.plot_" in cell.source
    ]
    assert plotting_cells and len(images) >= len(plotting_cells)
    if path in DIAGRAM_NOTEBOOKS and shutil.which("dot"):
        assert any("image/svg+xml" in output.get("data", {}) for output in _outputs(notebook))


def _path_without(program: str, folder: Path) -> str:
    """A PATH of one folder holding a link to every program on today's PATH but ``program``."""
    folder.mkdir()
    for directory in os.environ.get("PATH", "").split(os.pathsep):
        if not directory or not os.path.isdir(directory):
            continue
        for entry in os.scandir(directory):
            link = folder / entry.name
            if entry.name == program or os.path.lexists(link):
                continue  # the first of a name on PATH wins, as in a lookup
            if entry.is_file() and os.access(entry.path, os.X_OK):
                link.symlink_to(entry.path)
    return str(folder)


@pytest.mark.parametrize("path", DIAGRAM_NOTEBOOKS, ids=lambda path: path.stem)
def test_notebook_without_graphviz_shows_the_diagram_source(path, kernel_specs, monkeypatch,
                                                            tmp_path):
    """Graphviz's ``dot`` hidden from PATH (as on a machine with Python only): the notebook
    runs, and where the diagram would be drawn it says so and shows the Graphviz source."""
    monkeypatch.setenv("PATH", _path_without("dot", tmp_path / "bin"))
    assert shutil.which("dot") is None
    notebook = _execute(path, kernel_specs, monkeypatch)
    outputs = _outputs(notebook)
    assert not [output for output in outputs if "image/svg+xml" in output.get("data", {})]
    text = "".join(output.get("text", "") for output in outputs
                   if output.get("output_type") == "stream")
    assert "the Graphviz 'dot' program is not installed (apt-get install graphviz)" in text
    assert "digraph" in text and "name=plant" in text and "->" in text, text[:2000]
