"""The plant FMU in fmpy when a Python exception strikes inside one of its calls (issue 11).

A profile hook raises ``KeyboardInterrupt`` or ``RuntimeError`` at the FMU's n-th Python call,
for every n a call makes: fmi2Instantiate (the model's whole constructor, and pythonfmu's
import of the model), fmi2Reset, fmi2SetFMUstate, fmi2DeSerializeFMUstate and
fmi2ExitInitializationMode. Each time the host must get a clean result and keep running
(tests/fmpy_fault_child.py runs each sweep in a child, where a crash is a return code); and
a logger that raises must change nothing.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fmu_kit import launcher

from fmu_hosts import FMI_ERROR, H, N_MASSES, U, Messages, fmpy_slave
from fmu_hosts import fmu, fmu_dir, fmpy_reference, md, vr  # noqa: F401 (fixtures)

HERE = Path(__file__).parent
CHILD = HERE / "fmpy_fault_child.py"
FATAL = 4

pytestmark = pytest.mark.skipif(
    not sys.platform.startswith("linux") or launcher.find_compiler() is None,
    reason="the launcher is built on Linux with a C compiler")

# the fewest Python calls each FMI call makes (the model's constructor is most of the first two)
MIN_CALLS = {"instantiate": 100, "reset": 100, "setFMUstate": 20, "deSerializeFMUstate": 20,
             "exitInitializationMode": 10}
NO_EFFECT = "interrupted; the call had no effect"
# pythonfmu lost the exception that cut its run of the entry module short (see cable_slave.py)
DROPPED = "pythonfmu dropped it; no instance was created"


@pytest.mark.parametrize("exception", ["KeyboardInterrupt", "RuntimeError"])
@pytest.mark.parametrize("call", list(MIN_CALLS))
def test_an_exception_at_any_python_call_of_the_fmu_gives_a_clean_result(fmu_dir, call, exception):
    run = subprocess.run([sys.executable, str(CHILD), str(fmu_dir), exception, call],
                         capture_output=True, text=True, timeout=600)
    # a negative return code is the host killed by a signal: -11, SIGSEGV
    assert run.returncode == 0, (run.returncode, run.stderr[-3000:])
    r = json.loads(run.stdout.splitlines()[-1])
    assert r["calls"] >= MIN_CALLS[call]
    assert {rec["n"] for rec in r["records"]} == set(range(1, r["calls"] + 1))
    for rec in r["records"]:
        where = (rec["n"], rec["messages"])
        errors = [m for s, m in rec["messages"] if s >= FMI_ERROR]
        assert rec["counted"] >= rec["n"], where  # the hook did raise
        assert not rec["share_left"], where  # sys._cable_launcher is gone after the call
        # the interrupt raised again for the host never goes off inside its logger (lost there)
        assert rec["sigint_logger"] == 0, where
        if exception == "KeyboardInterrupt" and not any(DROPPED in m for m in errors):
            assert rec["caught"] == "KeyboardInterrupt" and rec["sigint_host"] == 1, where
        else:
            assert rec["caught"] is None and rec["sigint_host"] == 0, where
        failed = not rec["instance"] if call == "instantiate" else rec["status"] != 0 or rec["caught"] is not None
        assert errors or not failed, where  # a call that failed says why
        if rec["dead"] and call != "instantiate":
            # pythonfmu gave the instance up, and the host was told (fmi2Fatal, or the interrupt)
            assert rec["status"] == FATAL or rec["caught"], where
        elif rec["instance"]:
            assert rec["steps"], where  # anything else leaves an instance that steps on
        if any(NO_EFFECT in m for m in errors):
            assert rec["outputs"] == rec["before"], where
    # a fresh instance, after a garbage collection, runs as one made before the first fault
    assert r["fresh"] == r["clean"] and len(r["fresh"]) > 0


@pytest.mark.parametrize("raised", [RuntimeError, KeyboardInterrupt])
def test_a_logger_that_raises_changes_nothing(md, vr, fmu_dir, fmpy_reference, monkeypatch, raised):
    from fmpy.fmi1 import FMICallException
    from fmpy.fmi2 import fmi2CallbackLoggerTYPE

    # ctypes prints an exception a callback raises and drops it: collect them instead
    dropped = []
    monkeypatch.setattr(sys, "unraisablehook", lambda u: dropped.append(u.exc_type))
    # the same calls with a logger that keeps each message, and with one that then raises
    quiet, loud = Messages(), Messages()

    def raising(*args):
        loud._logger(*args)
        raise raised("the host's logger failed")

    loud.callbacks.logger = fmi2CallbackLoggerTYPE(raising)
    runs = []
    for messages in (quiet, loud):
        slave = fmpy_slave(md, fmu_dir, messages, name="logger")
        statuses, rows = [], []

        def status(fn, *args):
            try:
                fn(*args)
                statuses.append(0)
            except FMICallException as e:
                statuses.append(e.status)

        try:
            status(slave.doStep, 0.0, H)  # refused: not stepping
            slave.setupExperiment(startTime=0.0)
            slave.enterInitializationMode()
            status(slave.setReal, [vr["y1"]], [1.0])  # refused: an output
            status(slave.exitInitializationMode)
            status(slave.setReal, [vr["u"]], [float("nan")])  # refused: not finite
            status(slave.deSerializeFMUstate, b"not a state")
            slave.setReal([vr["u"]], [U])
            for i in range(50):
                slave.doStep(i * H, H)
                rows.append([(i + 1) * H, *slave.getReal([vr[f"y{k + 1}"] for k in range(N_MASSES)])])
        finally:
            slave.freeInstance()
        runs.append((statuses, np.array(rows), list(messages.log)))
    (quiet_statuses, quiet_rows, quiet_log), (loud_statuses, loud_rows, loud_log) = runs
    assert quiet_statuses == loud_statuses == [FMI_ERROR, FMI_ERROR, 0, FMI_ERROR, FMI_ERROR]
    assert np.array_equal(loud_rows, quiet_rows) and np.array_equal(loud_rows, fmpy_reference[:50])
    assert loud_log == quiet_log and len(dropped) == len(loud_log) and set(dropped) == {raised}
