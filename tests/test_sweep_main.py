"""``cosim.sweep`` without a main guard: from a plain script, from stdin and from a notebook.

The local pool's workers never import the user's ``__main__`` (cosim/study/workers.py), so a
top-level call is not run again in every worker. Each case sweeps the three in-process runs of
tests/test_sweep_data.py on 2 workers (about 2 s each).
"""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

from test_sweep import ROOT, rows
from test_sweep_data import client_folder

SCRIPT = """import cosim
print("top", flush=True)
table = cosim.sweep({spec!r}, out={out!r}, workers=2, figures=False)
print("rows", len(table), sorted(set(table["status"])), flush=True)
"""


def check(text, out):
    assert text.count("top") == 1, text          # the script ran once: not again in each worker
    assert "rows 3 ['ok']" in text, text
    assert len(rows(out)) == 3 and len({x["worker"] for x in rows(out)}) <= 2


@pytest.mark.parametrize("how", ["script", "stdin"])
def test_a_top_level_sweep_from_a_script_or_stdin_runs_once(tmp_path, how):
    spec, out = client_folder(tmp_path / "client"), tmp_path / "out"
    code = SCRIPT.format(spec=str(spec), out=str(out))
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    if how == "script":
        (tmp_path / "top.py").write_text(code)
        r = subprocess.run([sys.executable, tmp_path / "top.py"], capture_output=True, text=True, timeout=120,
                           cwd=tmp_path, env=env)
    else:
        r = subprocess.run([sys.executable, "-"], input=code, capture_output=True, text=True, timeout=120,
                           cwd=tmp_path, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    check(r.stdout, out)


def test_a_sweep_from_a_notebook_runs_once(tmp_path, monkeypatch):
    nbclient = pytest.importorskip("nbclient")
    nbformat = pytest.importorskip("nbformat")
    spec, out = client_folder(tmp_path / "client"), tmp_path / "out"
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(SCRIPT.format(spec=str(spec), out=str(out)))])
    monkeypatch.setenv("PYTHONPATH", str(ROOT))  # the kernel imports this source tree's cosim
    nbclient.NotebookClient(nb, timeout=120, kernel_name="python3",
                            resources={"metadata": {"path": str(tmp_path)}}).execute()
    check("".join(o.get("text", "") for o in nb.cells[0].outputs), out)
