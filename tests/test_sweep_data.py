"""What a sweep's runs read travels with their tasks: workers read no file of the client's.

A base scenario with a ``[[disturbance]] kind = "csv"`` force, swept over three plant masses
(in-process, 0.3 s each): the local pool's rows, then the same sweep on a dask worker in a
mount namespace (``unshare -m``) where the client's folder (spec, base, CSV, output) is hidden.
A changed CSV on resume is refused naming the file, and a worker that cannot do its part
makes the run lost (run again on resume), never a failed row.
"""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

from hidden_python import _namespace_error
from test_sweep import ROOT, cosim, results, rows

FORCE = "time,force\n0,0\n0.1,0.5\n0.3,-0.2\n"
BASE = '[[disturbance]]\nkind = "csv"\nmass = 1\nfile = "force.csv"\n'
SPEC = """[sweep]
name = "csv"
base = "base.toml"
metrics = ["final_abs_error", "max_abs_error_after_transient", "steps"]
[set]
"simulation.backend" = "inprocess"
"simulation.stop" = 0.3
[[grid]]
key = "plant.m_c"
values = [0.09, 0.1, 0.11]
"""


def client_folder(folder):
    folder.mkdir()
    (folder / "force.csv").write_text(FORCE)
    (folder / "base.toml").write_text(BASE)
    (folder / "sp.toml").write_text(SPEC)
    return folder / "sp.toml"


def sweep(spec, out, *args, status=0):
    r = cosim("sweep", spec, "--out", out, "--no-progress", "--no-figures", *args)
    assert r.returncode == status, r.stderr
    return r


@pytest.fixture(scope="module")
def local(tmp_path_factory):
    """The sweep on the local pool: (spec, folder)."""
    spec = client_folder(tmp_path_factory.mktemp("data") / "client")
    out = spec.parent / "local"
    sweep(spec, out, "--workers", "1")
    got = rows(out)
    assert len(got) == 3 and {x["status"] for x in got} == {"ok"}
    return spec, out


@pytest.mark.skipif(_namespace_error() is not None, reason=str(_namespace_error()))
def test_workers_that_cannot_see_the_clients_files_give_the_local_pools_rows(local, tmp_path):
    distributed = pytest.importorskip("distributed")
    spec = client_folder(tmp_path / "client")
    out = tmp_path / "client" / "dask"
    (tmp_path / "worker").mkdir()
    with distributed.LocalCluster(n_workers=0, processes=True, host="127.0.0.1", dashboard_address=None) as cluster:
        script = (f"mount -t tmpfs none '{spec.parent}' && test ! -e '{spec.parent / 'force.csv'}' && "
                  f"exec '{sys.executable}' -m distributed.cli.dask_worker {cluster.scheduler_address} "
                  f"--nthreads 1 --no-nanny --no-dashboard --local-directory '{tmp_path / 'worker'}'")
        env = {**os.environ, "PYTHONPATH": str(ROOT)}  # the worker runs the code under test, as the client does
        worker = subprocess.Popen(["unshare", "-m", "--propagation", "private", "sh", "-c", script], cwd="/", env=env,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        try:
            with distributed.Client(cluster.scheduler_address) as client:
                client.wait_for_workers(1, timeout=60)
            r = sweep(spec, out, "--scheduler", cluster.scheduler_address)
        finally:
            worker.terminate()
            worker.wait(timeout=30)
    assert "1 workers" in r.stderr
    assert results(out) == results(local[1])
    assert {x["worker"].split(":")[1] for x in rows(out)} == {str(worker.pid)}  # the hidden worker ran them


def test_a_changed_csv_on_resume_is_refused_naming_the_file(tmp_path):
    copy = client_folder(tmp_path / "client").parent
    sweep(copy / "sp.toml", copy / "local", "--workers", "1")
    before = (copy / "local" / "summary.csv").read_bytes()
    (copy / "force.csv").write_text(FORCE.replace("0.5", "0.7"))
    r = sweep(copy / "sp.toml", copy / "local", "--workers", "1", status=2)
    assert r.stderr.strip().splitlines() == [
        f"cosim sweep: error: --out {copy / 'local'}: {copy / 'force.csv'} changed since this sweep began; "
        "its rows were computed with the old content: restore the file, or choose a new --out"]
    assert (copy / "local" / "summary.csv").read_bytes() == before
    # the file as it was: the sweep resumes, nothing runs again
    (copy / "force.csv").write_text(FORCE)
    assert "3 already" in sweep(copy / "sp.toml", copy / "local", "--workers", "1").stdout


def test_a_bad_csv_is_refused_before_anything_is_written(tmp_path):
    spec = client_folder(tmp_path / "client")
    (spec.parent / "force.csv").write_text("time,force\n0,zero\n")
    r = sweep(spec, tmp_path / "out", status=2)
    assert "disturbance[0].file" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "out").exists()


class InProcessPool:
    """A pool that runs each task here, in this process (so a monkeypatch reaches it)."""

    def results(self, tasks):
        from cosim.study import pools

        # as the local and dask pools turn a worker's row into an outcome (before issue 23: always a row)
        outcome = getattr(pools, "outcome", lambda rid, row: pools.Outcome(rid, row))
        for t in tasks:
            yield outcome(t.run_id, pools.run_one(t))


def _no_fmu(task, blob):
    raise OSError("no space left on device")


def _no_module(*args, **kwargs):
    raise ModuleNotFoundError("No module named 'fmpy'")


def _no_data(scenario, texts):  # the tasks leave without the files their runs read
    return ()


UNFIT = {"no FMU": ("cosim.study.pools._fmu_for", _no_fmu), "import error": ("cosim.loop.runner.run_scenario", _no_module),
         "missing data": ("cosim.study.driver.carried", _no_data),
         "another version": ("cosim.study.pools._version", lambda: "0.0.1+other")}


@pytest.mark.parametrize("unfit", UNFIT.values(), ids=UNFIT.keys())
def test_a_worker_that_cannot_do_its_part_loses_the_run_and_a_resume_runs_it(tmp_path, monkeypatch, unfit):
    from cosim.study import LocalPool, execute, plan

    spec = client_folder(tmp_path / "client")
    out = tmp_path / "out"
    with monkeypatch.context() as m:
        m.setattr(*unfit)
        report = execute(plan(spec, out), InProcessPool(), progress=False, figures=False)
    assert report.ok == report.failed == 0 and len(report.lost) == 3, report
    assert all(why.split(": ", 1)[1].startswith(("WorkerUnfit", "ModuleNotFoundError")) for why in report.lost.values())
    assert rows(out) == []  # no final row: nothing a resume would skip
    again = execute(plan(spec, out), LocalPool(1), progress=False, figures=False)
    assert again.before == 0 and again.ok == 3 and not again.lost


def test_a_run_whose_own_computation_fails_is_still_a_failed_row(tmp_path, monkeypatch):
    from cosim.errors import CosimError
    from cosim.loop import runner
    from cosim.study import execute, plan

    def diverges(*args, **kwargs):
        raise CosimError("the loop diverged at t = 0.18 s")

    spec = client_folder(tmp_path / "client")
    monkeypatch.setattr(runner, "run_scenario", diverges)
    report = execute(plan(spec, tmp_path / "out"), InProcessPool(), progress=False, figures=False)
    assert report.failed == 3 and not report.lost
    assert {x["status"] for x in rows(tmp_path / "out")} == {"failed"}
