"""The FMU's launcher binary (fmu_kit/launcher): C hosts, Python hosts, errors.

A minimal FMI host written in C (tests/c_host/host.c) runs the extracted FMU in a
subprocess with a bare environment; fmpy and libcosimpy run it in this process,
where Python is already loaded.
"""
from __future__ import annotations

import atexit
import ctypes
import math
import os
import re
import shutil
import site
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from fmu_kit import launcher
from plant_fmu.build import MODEL_NAME, build_fmu

from fmu_hosts import (H, N_MASSES, STEPS, U, Messages, extract, fmpy_trajectory, guid_of,  # noqa: F401
                       log_lines, run_host, statuses, trajectory)
from fmu_hosts import fmpy_slave as _fmpy_slave
from fmu_hosts import fmu, fmu_dir, fmpy_reference, host, md, vr  # noqa: F401 (fixtures)

FMI2_FUNCTIONS = (
    "GetTypesPlatform GetVersion SetDebugLogging Instantiate FreeInstance SetupExperiment "
    "EnterInitializationMode ExitInitializationMode Terminate Reset GetReal GetInteger GetBoolean "
    "GetString SetReal SetInteger SetBoolean SetString GetFMUstate SetFMUstate FreeFMUstate "
    "SerializedFMUstateSize SerializeFMUstate DeSerializeFMUstate GetDirectionalDerivative "
    "SetRealInputDerivatives GetRealOutputDerivatives DoStep CancelStep GetStatus GetRealStatus "
    "GetIntegerStatus GetBooleanStatus GetStringStatus").split()

pytestmark = pytest.mark.skipif(
    not sys.platform.startswith("linux") or launcher.find_compiler() is None,
    reason="the launcher is built on Linux with a C compiler")

PROBE_SLAVE = '''
from pythonfmu import Fmi2Slave, Fmi2Causality, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Status


class Probe(Fmi2Slave):
    """Input ``mode`` selects what doStep does: 0 step, 1 log an OK message, 2 warn, 3 raise."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.mode = 0.0
        self.y = 0.0
        self.register_variable(Real("mode", causality=Fmi2Causality.input,
                                    variability=Fmi2Variability.continuous))
        self.register_variable(Real("y", causality=Fmi2Causality.output,
                                    variability=Fmi2Variability.continuous))

    def do_step(self, current_time, step_size):
        mode = int(self.mode)
        if mode == 1:
            self.log(f"probe info: 100% fine at t = {current_time!r}")
        elif mode == 2:
            self.log("probe warning: look here", Fmi2Status.warning)
        elif mode == 3:
            raise RuntimeError("probe raised on purpose")
        self.y = current_time + step_size
        return True
'''


# -- fixtures ---------------------------------------------------------------------------------

_guid = guid_of


@pytest.fixture(scope="session")
def light_dir(fmu3_light, tmp_path_factory) -> Path:
    """The ``--light`` build, extracted: its record names the build's Python by absolute paths."""
    return extract(fmu3_light, tmp_path_factory.mktemp("launcher_light_x"))


@pytest.fixture(scope="session")
def probe_dir(tmp_path_factory) -> Path:
    """A pythonfmu FMU that logs, warns or raises on demand, with the launcher installed."""
    from pythonfmu import FmuBuilder

    tmp = tmp_path_factory.mktemp("probe")
    script = tmp / "probe.py"
    script.write_text(PROBE_SLAVE)
    saved = list(sys.path)
    try:
        raw = Path(FmuBuilder.build_FMU(script, dest=tmp / "raw"))
    finally:
        sys.path[:] = saved
        sys.modules.pop("probe", None)
    with zipfile.ZipFile(raw) as z:
        entries = {i.filename: z.read(i.filename) for i in z.infolist() if not i.is_dir()}
    assert launcher.install(entries, "Probe") is None
    fmu = tmp / "Probe.fmu"
    with zipfile.ZipFile(fmu, "w") as z:
        for name, data in entries.items():
            z.writestr(name, data)
    return extract(fmu, tmp / "x")


def _record(fmu_dir: Path) -> dict:
    out = {}
    for line in (fmu_dir / "resources" / launcher.RECORD_FILE).read_text().splitlines():
        if line and not line.startswith("#"):
            key, _, value = line.partition("=")
            out.setdefault(key, []).append(value)
    return out


# -- what install() puts into the FMU -------------------------------------------------------------

def test_fmu_holds_launcher_wrapper_and_record(light_dir):
    binaries = light_dir / "binaries" / "linux64"
    assert (binaries / f"{MODEL_NAME}.so").stat().st_size < (binaries / launcher.INNER_LIBRARY).stat().st_size
    rec = _record(light_dir)
    assert rec["model_identifier"] == [MODEL_NAME]
    assert rec["guid"] == [_guid(light_dir)]
    assert rec["python_version"][0].startswith(f"{sys.version_info.major}.{sys.version_info.minor}.")
    assert Path(rec["libpython"][0]).is_file()
    assert rec["home"] == [sys.base_prefix]
    assert (Path(rec["stdlib"][0]) / "encodings" / "__init__.py").is_file()
    assert {str(Path(p).resolve()) for p in site.getsitepackages() if Path(p).is_dir()} <= set(rec["path"])


def test_launcher_exports_every_fmi2_function(fmu_dir):
    binaries = fmu_dir / "binaries" / "linux64"
    ours = ctypes.CDLL(str(binaries / f"{MODEL_NAME}.so"))
    theirs = ctypes.CDLL(str(binaries / launcher.INNER_LIBRARY))
    for name in FMI2_FUNCTIONS:
        assert hasattr(theirs, "fmi2" + name), name
        assert hasattr(ours, "fmi2" + name), name


def test_no_launcher_and_no_compiler_keeps_plain_binary_and_says_why(monkeypatch, caplog, md):
    from fmu_kit.launcher import compile as launcher_compile

    monkeypatch.setattr(launcher_compile, "find_compiler", lambda: None)
    monkeypatch.setattr(launcher_compile, "prebuilt", lambda: None)
    entries = {f"binaries/linux64/{MODEL_NAME}.so": b"plain pythonfmu binary",
               "modelDescription.xml": f'<fmiModelDescription guid="{md.guid}"/>'.encode()}
    with caplog.at_level("WARNING", logger="fmu_kit.launcher"):
        message = launcher.install(entries, MODEL_NAME)
    assert entries[f"binaries/linux64/{MODEL_NAME}.so"] == b"plain pythonfmu binary"
    assert f"binaries/linux64/{launcher.INNER_LIBRARY}" not in entries
    assert f"guid={md.guid}" in entries[f"resources/{launcher.RECORD_FILE}"].decode()
    assert "C compiler" in message
    # the caller decides: a --light build warns once (fmu_kit.build), a default one fails
    assert caplog.records == []


def test_prebuilt_launcher_is_used_only_for_its_python_and_sources(tmp_path):
    """The package's compiled launcher (setup.py) serves the Python minor version and the sources it was
    built for; another Python, or edited sources beside it, compile afresh (tests/test_wheel.py builds one)."""
    from fmu_kit.launcher import compile as launcher_compile

    for name in launcher_compile.SOURCES:
        shutil.copy(launcher_compile.HERE / name, tmp_path / name)
    (tmp_path / launcher_compile.PREBUILT).write_bytes(b"\x7fELF launcher")
    info = tmp_path / launcher_compile.PREBUILT_INFO
    here = f"{sys.version_info[0]}.{sys.version_info[1]}"
    info.write_text(f"python={here}\nsources={launcher_compile.sources_digest(tmp_path)}\n")
    assert launcher_compile.prebuilt(tmp_path) == tmp_path / launcher_compile.PREBUILT
    info.write_text(f"python=3.{sys.version_info[1] + 1}\nsources={launcher_compile.sources_digest(tmp_path)}\n")
    assert launcher_compile.prebuilt(tmp_path) is None
    info.write_text(f"python={here}\nsources={launcher_compile.sources_digest(tmp_path)}\n")
    with open(tmp_path / "proxy.c", "a") as f:
        f.write("/* edited */\n")
    assert launcher_compile.prebuilt(tmp_path) is None


def test_cc_that_does_not_exist_is_reported(monkeypatch):
    from fmu_kit.launcher import compile as launcher_compile

    monkeypatch.setattr(launcher_compile, "prebuilt", lambda: None)  # as in a checkout: none compiled
    monkeypatch.setenv("CC", "/nonexistent/bin/cc")
    assert launcher.find_compiler() is None
    entries = {f"binaries/linux64/{MODEL_NAME}.so": b"plain"}
    assert "CC=/nonexistent/bin/cc" in launcher.install(entries, MODEL_NAME)
    assert entries[f"binaries/linux64/{MODEL_NAME}.so"] == b"plain"


def test_digest_is_stable_bytes():
    assert launcher.digest() == launcher.digest()
    assert isinstance(launcher.digest(), bytes) and len(launcher.digest()) == 32


# -- a C host with a bare environment ------------------------------------------------------------

def test_c_host_matches_fmpy(host, fmu_dir, md, vr, fmpy_reference):
    run = run_host(host, fmu_dir, md.guid, vr["u"], [vr[f"y{i + 1}"] for i in range(N_MASSES)], "run",
                   str(STEPS))
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    rows = trajectory(run.stdout)
    assert rows.shape == (STEPS, 1 + N_MASSES)
    assert statuses(run.stdout) == {"setupExperiment": 0, "enterInitializationMode": 0,
                                     "exitInitializationMode": 0, "python_env_left": 0, "setReal": 0,
                                     "terminate": 0}
    # the same steps in both hosts (the launcher's C step, as in fmpy): the trajectory bit for bit
    assert np.array_equal(rows, fmpy_reference)
    # the held force moves the cable: the comparison is not between two constants
    assert np.ptp(rows[:, 1]) > 1e-3


def test_c_host_error_statuses(host, fmu_dir, md, vr):
    run = run_host(host, fmu_dir, md.guid, vr["u"], [vr["y1"]], "errors")
    assert run.returncode == 0, run.stdout + run.stderr
    s = statuses(run.stdout)
    assert s["setReal_nan"] == 3
    assert s["doStep_before_init"] == 3
    assert s["doStep_bad_point"] == 3
    assert s["doStep_null"] == 3
    assert s["doStep_ok"] == 0 and s["terminate"] == 0
    assert s["second_instance"] == 1
    assert "freed" in run.stdout
    log = log_lines(run.stdout)
    assert len(log) == 3, log  # one message per refused call, none for the NULL instance
    assert log[0].startswith("LOG 3 ") and re.search(r"\bu = nan\b", log[0])
    assert "fmi2DoStep" in log[1]
    assert "currentCommunicationPoint = 0.5" in log[2]


def test_c_host_logging_fatal_and_dead_instance(host, probe_dir):
    vr_mode, vr_y = 0, 1
    md_text = (probe_dir / "modelDescription.xml").read_text()
    assert re.search(r'name="mode"[^>]*valueReference="0"', md_text)
    run = run_host(host, probe_dir, guid_of(probe_dir), vr_mode, [vr_y], "probe")
    assert run.returncode == 0, run.stdout + run.stderr
    s = statuses(run.stdout)
    assert s["step_info_logging_off"] == 0
    assert s["step_warning"] == 1
    assert s["setDebugLogging_all"] == 0 and s["step_info_logging_on"] == 0
    assert s["setDebugLogging_warnings"] == 0 and s["step_info_filtered"] == 0
    assert s["step_warning_filtered"] == 1
    assert s["doStep_raises"] == 4
    assert s["doStep_dead"] == 3 and s["getReal_dead"] == 3
    assert "freed" in run.stdout
    lines = run.stdout.splitlines()
    status_line = re.compile(r"^\w+ -?\d+$|^freed$")

    def logged_before(what):
        """The output lines (messages, some of several lines) between a call and the one before."""
        i = next(k for k, line in enumerate(lines) if line.startswith(what + " "))
        j = max((k for k in range(i) if status_line.match(lines[k])), default=-1)
        return lines[j + 1:i]

    assert logged_before("step_info_logging_off") == []
    assert logged_before("step_warning") == ["LOG 1 logStatusWarning: probe warning: look here"]
    # '%' reaches a printf-style logger intact
    assert logged_before("step_info_logging_on") == ["LOG 0 logAll: probe info: 100% fine at t = 0.002"]
    assert logged_before("step_info_filtered") == []
    assert len(logged_before("step_warning_filtered")) == 1
    fatal = logged_before("doStep_raises")
    assert fatal[0].startswith("LOG 4 ") and "probe raised on purpose" in "\n".join(fatal)
    dead = logged_before("doStep_dead")
    assert len(dead) == 1 and dead[0].startswith("LOG 3 ") and "earlier fmi2Fatal" in dead[0]


@pytest.mark.parametrize("key, value, named", [
    ("libpython", "/nonexistent/lib/libpython3.so.1.0", "/nonexistent/lib/libpython3.so.1.0"),
    ("stdlib", "/nonexistent/lib/python3", "/nonexistent/lib/python3/encodings/__init__.py"),
])
def test_missing_python_gives_one_clear_message(host, light_dir, vr, tmp_path, key, value, named):
    copy = shutil.copytree(light_dir, tmp_path / "fmu")
    record = copy / "resources" / launcher.RECORD_FILE
    record.write_text(re.sub(rf"^{key}=.*$", f"{key}={value}", record.read_text(), flags=re.M))
    run = run_host(host, copy, _guid(copy), vr["u"], [vr["y1"]], "missing")
    assert run.returncode == 0, run.stdout + run.stderr
    assert "instantiate NULL" in run.stdout
    log = log_lines(run.stdout)
    assert len(log) == 1, log
    assert log[0].startswith("LOG 3 ")
    for part in (named, str(record), "cosim build", "Python " + _record(light_dir)["python_version"][0]):
        assert part in log[0]


def test_wrong_guid_is_refused(host, fmu_dir, md, vr):
    run = run_host(host, fmu_dir, "not-the-guid", vr["u"], [vr["y1"]], "missing")
    assert run.returncode == 0 and "instantiate NULL" in run.stdout
    assert "not-the-guid" in log_lines(run.stdout)[0]


# -- Python hosts: the running interpreter --------------------------------------------------------

def test_fmpy_validate(fmu):
    from fmpy.validation import validate_fmu
    assert validate_fmu(str(fmu)) == []


def test_fmpy_uses_the_running_interpreter(md, fmu_dir):
    before = {k: os.environ.get(k) for k in ("PYTHONHOME", "PYTHONPATH")}
    slave = _fmpy_slave(md, fmu_dir)
    try:
        # the slave's module was imported into this interpreter
        assert "cable_fmu" in sys.modules
        assert {k: os.environ.get(k) for k in before} == before
    finally:
        slave.freeInstance()


def test_launcher_does_not_change_fmpy_results(md, vr, fmu_dir, fmpy_reference, tmp_path):
    # the same FMU with pythonfmu's plain binary put back
    plain = shutil.copytree(fmu_dir, tmp_path / "plain")
    binaries = plain / "binaries" / "linux64"
    (binaries / launcher.INNER_LIBRARY).replace(binaries / f"{MODEL_NAME}.so")
    # plain pythonfmu can crash this process at exit (a static destroyed before the
    # destructor function that resets it); reset it first, as the launcher does
    wrapper = ctypes.CDLL(str(binaries / f"{MODEL_NAME}.so"))
    atexit.register(wrapper.finalizePythonInterpreter)
    assert np.array_equal(fmpy_trajectory(md, vr, plain, STEPS), fmpy_reference)


def test_fmpy_error_statuses(md, vr, fmu_dir):
    from fmpy.fmi1 import FMICallException

    messages = Messages()
    slave = _fmpy_slave(md, fmu_dir, messages)
    try:
        with pytest.raises(FMICallException) as e:
            slave.setReal([vr["u"]], [math.nan])
        assert e.value.status == 3
        assert re.search(r"\bu = nan\b", messages.log[-1][1]) and messages.log[-1][0] == 3
        with pytest.raises(FMICallException) as e:
            slave.doStep(currentCommunicationPoint=0.0, communicationStepSize=H)
        assert e.value.status == 3
        slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()
        slave.exitInitializationMode()
        with pytest.raises(FMICallException) as e:
            slave.doStep(currentCommunicationPoint=0.5, communicationStepSize=H)
        assert e.value.status == 3 and "currentCommunicationPoint" in messages.log[-1][1]
        n = len(messages.log)
        slave.doStep(currentCommunicationPoint=0.0, communicationStepSize=H)
        assert len(messages.log) == n  # a good step logs nothing
    finally:
        slave.freeInstance()


def test_libcosim_matches_fmpy(fmu, vr, fmpy_reference):
    libcosim = pytest.importorskip("libcosimpy.CosimExecution")
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    steps = 200  # libcosim is slow per step
    execution = libcosim.CosimExecution.from_step_size(step_size=int(round(H * 1e9)))
    index = execution.add_local_slave(local_slave=CosimLocalSlave(fmu_path=str(fmu), instance_name="plant"))
    assert index >= 0
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer=observer)
    assert execution.real_initial_value(index, vr["u"], U)
    vr_y = [vr[f"y{i + 1}"] for i in range(N_MASSES)]
    rows = []
    for _ in range(steps):
        assert execution.step()
        rows.append(observer.last_real_values(index, vr_y))
    execution.stop()
    assert np.max(np.abs(np.array(rows) - fmpy_reference[:steps, 1:])) <= 1e-12
