"""docs/paper.ipynb: stored without outputs, and it executes (nbclient, a fresh kernel, this source tree).

It is executed from a temporary folder outside the repository, as a user who installed the
package runs it anywhere (issue 24): it names the shipped scenarios, not repository paths.
"""
import base64
from pathlib import Path

import nbclient
import nbformat

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOK = ROOT / "docs" / "paper.ipynb"
# a cell that takes this long is hung, not slow (the whole notebook takes about 11 s)
CELL_TIMEOUT = 600


def code_cells(nb):
    return [c for c in nb.cells if c.cell_type == "code"]


def test_the_notebook_is_stored_without_outputs():
    nb = nbformat.read(NOTEBOOK, as_version=4)
    nbformat.validate(nb)
    assert code_cells(nb) and all(c.outputs == [] and c.execution_count is None for c in code_cells(nb))


def test_the_notebook_executes_from_a_folder_outside_the_repository_and_draws_the_figures(monkeypatch, tmp_path):
    nb = nbformat.read(NOTEBOOK, as_version=4)
    # the kernel imports this source tree's cosim, whatever copy is installed
    monkeypatch.setenv("PYTHONPATH", str(ROOT))
    # its working folder is outside the repository (nothing of it above), and empty
    assert ROOT not in tmp_path.resolve().parents
    monkeypatch.chdir(tmp_path)
    client = nbclient.NotebookClient(nb, timeout=CELL_TIMEOUT, kernel_name="python3",
                                     resources={"metadata": {"path": str(tmp_path)}})
    client.execute()  # raises CellExecutionError, naming the cell, if any cell fails
    outputs = [o for c in code_cells(nb) for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    images = [base64.b64decode(o.data["image/png"]) for o in outputs if "image/png" in o.get("data", {})]
    # Figs. 2, 3/4a, 4b, 5a, 5b, the three laws in one plot, the heat map
    assert len(images) == 7 and all(i.startswith(b"\x89PNG") for i in images)
    text = "".join(o.get("data", {}).get("text/plain", "") + o.get("text", "") for o in outputs)
    assert "<cosim.Run: closed loop, law boundary_layer, 10000 steps of 0.001 s (inprocess)" in text
    assert "chattering-reduced (law = equivalent)" in text and "adaptive (scenario adaptive" in text
