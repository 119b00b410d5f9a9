"""The plant FMU as a strict FMI 2.0 host sees it (issue 11).

Resource URIs in every form the standard allows, FMU states (free, garbage, foreign,
invalid), NULL arrays and pointers, the call-order table, interrupts during stepping,
the launcher's C step against cable_core.step_into, and the glibc the launcher needs.
The C host (tests/c_host/host.c) runs in a bare environment; fmpy runs in this process.
"""
from __future__ import annotations

import json
import math
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fmu_kit import launcher
from plant_fmu import cable_core

from fmu_hosts import (FMI_ERROR, H, N_MASSES, U, Messages, extract, fmpy_slave, log_lines, run_host, statuses,
                       trajectory)
from fmu_hosts import fmu, fmu_dir, fmpy_reference, host, md, vr  # noqa: F401 (fixtures)

HERE = Path(__file__).parent

pytestmark = pytest.mark.skipif(
    not sys.platform.startswith("linux") or launcher.find_compiler() is None,
    reason="the launcher is built on Linux with a C compiler")


def _y(vr) -> list[int]:
    return [vr[f"y{i + 1}"] for i in range(N_MASSES)]


# -- resource location: file:///p, file:/p, file://localhost/p, with %-escapes -----------------

# a space, a '%' and a literal "%20", which pythonfmu alone would turn into a space
ODD = "odd dir, with space 100% and %20"


@pytest.fixture(scope="module")
def odd_dir(fmu_dir, tmp_path_factory) -> Path:
    return shutil.copytree(fmu_dir, tmp_path_factory.mktemp("uri") / ODD / "fmu")


@pytest.mark.parametrize("form", ["three", "one", "localhost"])
def test_every_resource_uri_form_runs_in_a_c_host(host, odd_dir, md, vr, fmpy_reference, form):
    run = run_host(host, odd_dir, md.guid, vr["u"], _y(vr), "run", "50", uri=form)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    assert log_lines(run.stdout) == []
    assert np.array_equal(trajectory(run.stdout), fmpy_reference[:50])


@pytest.mark.parametrize("prefix", ["file://", "file:", "file://localhost"])
def test_every_resource_uri_form_runs_in_fmpy(md, vr, odd_dir, fmpy_reference, prefix):
    from fmpy.fmi2 import FMU2Slave

    uri = prefix + (odd_dir / "resources").as_uri()[len("file://"):]  # %-escaped by pathlib
    messages = Messages()
    slave = FMU2Slave(guid=md.guid, unzipDirectory=str(odd_dir), modelIdentifier="CableFmu", instanceName="uri")
    slave.component = slave.fmi2Instantiate(b"uri", 1, md.guid.encode(), uri.encode(), messages.callbacks, 0, 0)
    assert slave.component, messages.log
    try:
        slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()
        slave.exitInitializationMode()
        slave.setReal([vr["u"]], [U])
        rows = []
        for i in range(20):
            slave.doStep(i * H, H)
            rows.append([(i + 1) * H, *slave.getReal(_y(vr))])
        assert np.array_equal(np.array(rows), fmpy_reference[:20])
    finally:
        slave.freeInstance()


@pytest.mark.parametrize("uri", ["http://example.org/resources", "file://otherhost/resources", "resources"])
def test_a_resource_location_that_is_not_a_local_file_is_refused_with_a_message(md, odd_dir, uri):
    from fmpy.fmi2 import FMU2Slave

    messages = Messages()
    slave = FMU2Slave(guid=md.guid, unzipDirectory=str(odd_dir), modelIdentifier="CableFmu", instanceName="bad")
    component = slave.fmi2Instantiate(b"bad", 1, md.guid.encode(), uri.encode(), messages.callbacks, 0, 0)
    assert not component
    assert [s for s, _ in messages.log] == [3] and uri in messages.log[0][1]


# -- NULL arrays and pointers ---------------------------------------------------------------

def test_null_arrays_and_pointers_give_fmi2error_with_a_message(host, fmu_dir, md, vr):
    run = run_host(host, fmu_dir, md.guid, vr["u"], _y(vr), "nulls")
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-2000:]
    s = statuses(run.stdout)
    refused = [k for k in s if "_null" in k or k.endswith(("_bogus", "_short"))]
    assert len(refused) >= 26
    for what in refused:
        expected = 0 if what == "freeFMUstate_null" else FMI_ERROR  # FMI 2.0.4: a NULL state is ignored
        assert s[what] == expected, what
    assert s["getReal_empty"] == s["setReal_empty"] == 0
    assert s["getFMUstate_ok"] == s["freeFMUstate_ok"] == s["doStep_after"] == 0
    log = log_lines(run.stdout)
    assert not [line for line in log if line.startswith(("LOG 4", "LOG 2"))], log
    assert len([line for line in log if line.startswith("LOG 3 ")]) == len(refused) - 1
    assert "freed" in run.stdout


# -- FMU states -----------------------------------------------------------------------------

def _state_variants(good: dict) -> dict:
    """Bytes that are not a state of this FMU, or not a valid one."""
    def edited(**changes):
        state = json.loads(json.dumps(good))
        for key, value in changes.items():
            if key in ("m_c", "k", "c"):
                state["par"][key] = value
            else:
                state[key] = value
        return json.dumps(state).encode()

    other_n = json.loads(json.dumps(good))
    other_n.update(n=5, x=other_n["x"] + [0.0] * 4, d=other_n["d"] + [0.0] * 2)
    return {
        "garbage": (b"\x00\xffnot a state", "not readable"),
        "another FMU's state": (json.dumps({"mode": 0.0, "y": 0.0}).encode(), "not a state of this FMU"),
        "another N's state": (json.dumps(other_n).encode(), "5 masses"),
        "m_c = -1": (edited(m_c=-1.0), "m_c must be finite and > 0, got -1.0"),
        "k = 0": (edited(k=0.0), "k must be finite and > 0, got 0.0"),
        "c = -5": (edited(c=-5.0), "c must be finite and >= 0, got -5.0"),
        "empty parameter table": (edited(par={}), "parameter table is incomplete"),
        "a NaN": (edited(time=math.nan), "non-finite"),
    }


def test_states_free_to_null_and_refuse_what_is_not_one_of_ours(host, fmu_dir, md, vr, tmp_path):
    good = tmp_path / "good.json"
    first = run_host(host, fmu_dir, md.guid, vr["u"], _y(vr), "states", str(good))
    assert first.returncode == 0, first.stdout + first.stderr
    s = statuses(first.stdout)
    assert s["getFMUstate"] == s["serializedFMUstateSize"] == s["serializeFMUstate"] == s["freeFMUstate"] == 0
    assert s["free_sets_null"] == 1
    variants = _state_variants(json.loads(good.read_bytes()))
    files = []
    for k, (data, _) in enumerate(variants.values()):
        files.append(tmp_path / f"variant{k}.bin")
        files[-1].write_bytes(data)
    run = run_host(host, fmu_dir, md.guid, vr["u"], _y(vr), "states", str(tmp_path / "again.json"), str(good),
                   *map(str, files))
    assert run.returncode == 0, run.stdout + run.stderr
    s = statuses(run.stdout)
    # the FMU's own state is accepted and set; every variant is refused, each with its message
    assert (s["deserialize_1"], s["set_1"], s["free_1"]) == (0, 0, 0)
    log = log_lines(run.stdout)
    assert not [line for line in log if line.startswith("LOG 4")], log
    errors = [line for line in log if line.startswith("LOG 3 ")]
    assert len(errors) == len(variants)
    for k, (name, (_, says)) in enumerate(variants.items(), start=2):
        assert s[f"deserialize_{k}"] == FMI_ERROR, name
        assert f"set_{k}" not in s, name
        assert "fmi2DeSerializeFMUstate" in errors[k - 2] and says in errors[k - 2], (name, errors[k - 2])
    assert s["doStep_after"] == 0


def test_fmpy_free_state_sets_null_and_invalid_state_is_refused(md, vr, fmu_dir):
    from fmpy.fmi1 import FMICallException

    messages = Messages()
    slave = fmpy_slave(md, fmu_dir, messages)
    try:
        slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()
        slave.exitInitializationMode()
        state = slave.getFMUstate()
        good = json.loads(bytes(slave.serializeFMUstate(state)))
        slave.freeFMUstate(state)
        assert state.value is None
        for name, (data, says) in _state_variants(good).items():
            with pytest.raises(FMICallException) as e:
                slave.deSerializeFMUstate(data)
            assert e.value.status == FMI_ERROR, name
            assert says in messages.log[-1][1], (name, messages.log[-1])
        slave.doStep(0.0, H)
    finally:
        slave.freeInstance()


# -- the call-order table ----------------------------------------------------------------------

MODES = ("instantiated", "initialization mode", "step mode", "terminated", "error")
ALL = set(MODES)
BEFORE_END = {"instantiated", "initialization mode", "step mode"}
# FMI 2.0.4, section 4.2.4 (as the Reference FMUs' MASK_fmi2* masks), in this FMU's modes; a
# refused call keeps the mode. fmi2GetReal also when just instantiated, to read start values.
TABLE = {
    "setupExperiment": {"instantiated"},
    "enterInitializationMode": {"instantiated"},
    "exitInitializationMode": {"initialization mode"},
    "doStep": {"step mode"},
    "terminate": {"step mode"},
    "getReal": ALL, "getInteger": ALL, "getBoolean": ALL, "getString": ALL,
    "setReal": BEFORE_END, "setInteger": BEFORE_END, "setBoolean": BEFORE_END, "setString": BEFORE_END,
    "getFMUstate": ALL, "setFMUstate": ALL,
}


def _reach(slave, vr, mode: str) -> None:
    if mode == "instantiated":
        return
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    if mode == "initialization mode":
        return
    if mode == "error":
        from fmpy.fmi1 import FMICallException

        slave.setReal([vr["m_c"]], [0.0])
        with pytest.raises(FMICallException):
            slave.exitInitializationMode()
        return
    slave.exitInitializationMode()
    if mode == "terminated":
        slave.terminate()


def _call(slave, vr, name: str, state) -> None:
    args = {"setupExperiment": (None, 0.0), "doStep": (0.0, H), "getReal": ([vr["u"]],),
            "setReal": ([vr["u"]], [0.25]), "getInteger": ([],), "getBoolean": ([],), "getString": ([],),
            "setInteger": ([], []), "setBoolean": ([], []), "setString": ([], []), "setFMUstate": (state,)}
    getattr(slave, name)(*args.get(name, ()))


@pytest.mark.parametrize("mode", MODES)
def test_each_call_in_each_mode_follows_the_table(md, vr, fmu_dir, mode):
    from fmpy.fmi1 import FMICallException

    for name, allowed in TABLE.items():
        messages = Messages()
        slave = fmpy_slave(md, fmu_dir, messages, name=f"{mode}-{name}")
        try:
            _reach(slave, vr, mode)
            state = slave.getFMUstate() if name == "setFMUstate" else None
            before = len(messages.log)
            try:
                _call(slave, vr, name, state)
                status = 0
            except FMICallException as e:
                status = e.status
            said = [m for s, m in messages.log[before:] if s >= FMI_ERROR]
            if mode in allowed:
                assert status == 0, (name, mode, said)
            else:
                assert status == FMI_ERROR, (name, mode)
                assert len(said) == 1 and f"fmi2{name[0].upper()}{name[1:]} is not allowed in {mode}" in said[0], \
                    (name, mode, said)
            if state is not None:
                slave.freeFMUstate(state)
        finally:
            slave.freeInstance()


# -- interrupts ------------------------------------------------------------------------------

def test_an_interrupt_never_steps_twice_and_always_reaches_the_host(fmu_dir):
    run = subprocess.run([sys.executable, str(HERE / "fmpy_interrupt_child.py"), str(fmu_dir), "30"],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-3000:]
    r = json.loads(run.stdout.splitlines()[-1])
    # the model was interrupted, each time the call said so, had no effect (it was made again)
    # or took effect once, and the interrupt was raised again for this Python
    assert r["raised_in_model"] >= 30
    assert r["interrupted_messages"] == r["raised_in_model"]
    assert r["sigint"] == r["interrupted_messages"]
    assert r["retries"] >= 1 and r["fatal"] == 0
    # and the run is the run without interrupts, bit for bit: no step lost, none taken twice
    assert len(r["interrupted"]) == len(r["clean"]) > 0
    assert r["interrupted"] == r["clean"]


# -- the C step is cable_core.step_into --------------------------------------------------------

def _pure_python(inputs, h: float, n: int = N_MASSES) -> np.ndarray:
    """cable_core's step over ``inputs`` (u, d1): the definition the C step must reproduce."""
    p = cable_core.CableParams(n=n)
    m, w = cable_core.ROWS(n), cable_core.WIDTH(n)
    y0, _ = cable_core.equilibrium(p, 6.0)
    z = list(y0) + [0.0] * n + [0.0] * (n + 1) + [1.0]
    phi = cable_core.propagator(p, h)
    rows = []
    for u, d in inputs:
        z[m], z[m + 1] = u, d
        out = [0.0] * m
        assert cable_core.step_into(phi, z, out, m, w)
        z[:m] = out
        rows.append(list(out))
    return np.array(rows)


@pytest.mark.parametrize("n", [3, 5])  # the C loop takes rows four at a time: 6 and 10 rows
def test_the_c_step_is_bit_identical_to_step_into(request, tmp_path, monkeypatch, n):
    from fmpy import read_model_description

    fmu_path = request.getfixturevalue(f"fmu{n}")
    fmu_dir = extract(fmu_path, tmp_path / "x")
    md = read_model_description(str(fmu_path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    rng = np.random.default_rng(11)
    inputs = [(float(u), float(d)) for u, d in zip(rng.uniform(-1, 1, 2000), rng.uniform(-0.2, 0.2, 2000))]
    slave = fmpy_slave(md, fmu_dir)
    model = sys.modules["cable_fmu"]  # the FMU's model, as pythonfmu imported it
    python_steps = []
    monkeypatch.setattr(model, "step_into", lambda *a: python_steps.append(1) or cable_core.step_into(*a))
    outs = [vr[f"y{i + 1}"] for i in range(n)] + [vr[f"v{i + 1}"] for i in range(n)]
    try:
        slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()
        slave.exitInitializationMode()
        rows = []
        for i, (u, d) in enumerate(inputs):
            slave.setReal([vr["u"], vr["d1"]], [u, d])
            slave.doStep(i * H, H)
            rows.append(slave.getReal(outs))
    finally:
        slave.freeInstance()
    assert np.array_equal(np.array(rows), _pure_python(inputs, H, n))
    # the model computed phi and took the first step; the launcher's C loop took the rest
    assert len(python_steps) == 1


def test_libcosim_with_its_noisy_step_is_bit_identical_to_step_into(fmu, vr):
    libcosim = pytest.importorskip("libcosimpy.CosimExecution")
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    steps = 300
    execution = libcosim.CosimExecution.from_step_size(step_size=int(round(H * 1e9)))
    index = execution.add_local_slave(local_slave=CosimLocalSlave(fmu_path=str(fmu), instance_name="plant"))
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer=observer)
    assert execution.real_initial_value(index, vr["u"], U)
    outs = _y(vr) + [vr[f"v{i + 1}"] for i in range(N_MASSES)]
    rows = []
    for _ in range(steps):
        assert execution.step()
        rows.append(observer.last_real_values(index, outs))
    execution.stop()
    assert np.array_equal(np.array(rows), _pure_python([(U, 0.0)] * steps, H))


# -- what a host sees in messages, and needs of its system ----------------------------------------

def test_value_references_are_printed_unsigned(md, fmu_dir):
    from fmpy.fmi1 import FMICallException

    messages = Messages()
    slave = fmpy_slave(md, fmu_dir, messages)
    try:
        with pytest.raises(FMICallException):
            slave.getReal([4294967295])
        assert "valueReference 4294967295 " in messages.log[-1][1] and "-1" not in messages.log[-1][1]
    finally:
        slave.freeInstance()


def test_the_launcher_needs_no_glibc_newer_than_2_33(fmu_dir):
    objdump = shutil.which("objdump")
    if objdump is None:
        pytest.skip("objdump (binutils) is not installed")
    out = subprocess.run([objdump, "-T", str(fmu_dir / "binaries" / "linux64" / "CableFmu.so")],
                         capture_output=True, text=True, check=True).stdout
    needed = {(int(a), int(b)) for a, b in re.findall(r"\(GLIBC_(\d+)\.(\d+)(?:\.\d+)?\)", out)}
    assert needed and max(needed) <= (2, 33), sorted(needed)
