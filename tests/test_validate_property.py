"""Random sequences of FMI calls with random values, each replayed in a child process.

The host never crashes (a crash or hang of the child is a test failure that names the
call), every status is a valid fmi2Status, and after every accepted fmi2DoStep each
output of our FMU is finite. Run as a script, this module is the child: it replays one
sequence through ``cosim.compliance.fmi2`` and writes what happened as JSON.
"""
import json
import math
import subprocess
import sys
import zipfile
from pathlib import Path

NAN, INF = math.nan, math.inf
TIMEOUT = 60


# -- the child ---------------------------------------------------------------------------------
def replay(config: dict, trace_fd: int) -> list[dict]:
    from cosim.compliance.fmi2 import WARNING, Instance, Library

    lib = Library(Path(config["binary"]), trace_fd)
    inst = Instance(lib, config["guid"], Path(config["root"]) / "resources", "random")
    assert inst.instantiate(), "fmi2Instantiate returned NULL"
    outputs = config["outputs"]
    t, state, out = 0.0, None, []
    for op, *args in config["calls"]:
        record = {"op": op}
        if op == "setup":
            record["status"] = inst.setup_experiment(args[0])
            if record["status"] <= WARNING:
                t = args[0]
        elif op == "enter":
            record["status"] = inst.enter_initialization_mode()
        elif op == "exit":
            record["status"] = inst.exit_initialization_mode()
        elif op == "terminate":
            record["status"] = inst.terminate()
        elif op == "reset":
            record["status"] = inst.reset()
            t = 0.0
        elif op == "set_real":
            record["status"] = inst.set("Real", args[0], args[1])
        elif op == "get_real":
            record["status"] = inst.get("Real", args[0])[0]
        elif op == "set_integer":
            record["status"] = inst.set("Integer", args[0], args[1])
        elif op == "step":
            start = t if args[0] == "now" else args[0]
            record["status"] = inst.do_step(start, args[1])
            record["call"] = inst.last
            if record["status"] <= WARNING:
                t = start + args[1]
                status, values = inst.get("Real", outputs)
                record["outputs"], record["get_status"] = values, status
        elif op == "get_state":
            if state is not None:
                inst.free_state(state)
            record["status"], state = inst.get_state()
            if record["status"] > WARNING:
                state = None
        elif op == "set_state":
            if state is None:
                continue
            record["status"] = inst.set_state(state)
        elif op == "serialize":
            if state is None:
                continue
            record["status"], data = inst.serialize(state)
            if record["status"] <= WARNING:
                record["status"], restored = inst.deserialize(data)
                if record["status"] <= WARNING:
                    inst.free_state(state)
                    state = restored
        out.append(record)
    if state is not None:
        inst.free_state(state)
    inst.free_instance()
    return out


if __name__ == "__main__":
    import os

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    config_file, result_file, trace_file = sys.argv[1:4]
    fd = os.open(trace_file, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    result = replay(json.loads(Path(config_file).read_text()), fd)
    Path(result_file).write_text(json.dumps(result))
    os._exit(0)


# -- the property --------------------------------------------------------------------------------
import pytest  # noqa: E402
from hypothesis import HealthCheck, example, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@pytest.fixture(scope="module")
def fmu_config(fmu3, tmp_path_factory):
    """Where the child finds our extracted FMU, and the value references of its outputs."""
    from cosim.compliance.model import read_model_info
    from cosim.compliance.static import platform_binary

    root = tmp_path_factory.mktemp("random_calls") / "fmu"
    with zipfile.ZipFile(fmu3) as z:
        z.extractall(root)
        info = read_model_info(z.read("modelDescription.xml"))
    return {"root": str(root), "binary": str(platform_binary(root, info)), "guid": info.guid,
            "outputs": [v.vr for v in info.of("output")]}


VALUES = st.one_of(st.sampled_from([0.0, -0.0, 0.114, 1.0, -5.0, 6.0, NAN, INF, -INF, 1e-300, 1e300]),
                   st.floats(allow_nan=True, allow_infinity=True), st.floats(-10, 10))
STEPS = st.one_of(st.sampled_from([1e-3, 1e-3, 0.1, 0.0, -1e-3, NAN, INF, 1e-12, 10.0, 1e6, 1e200]),
                  st.floats(allow_nan=True, allow_infinity=True))
REAL_VRS = list(range(20)) + [999]  # u, y1..y3, v1..v3, parameters, d1..d3, and one that does not exist


def calls():
    vrs = st.lists(st.sampled_from(REAL_VRS), min_size=1, max_size=3)
    one = st.one_of(
        st.tuples(st.just("setup"), st.sampled_from([0.0, 1.5, -2.0])),
        st.tuples(st.just("enter")), st.tuples(st.just("exit")), st.tuples(st.just("terminate")),
        st.tuples(st.just("reset")),
        vrs.flatmap(lambda v: st.tuples(st.just("set_real"), st.just(v), st.lists(VALUES, min_size=len(v),
                                                                                     max_size=len(v)))),
        st.tuples(st.just("get_real"), vrs),
        st.tuples(st.just("set_integer"), st.just([0]), st.just([1])),
        st.tuples(st.just("step"), st.one_of(st.just("now"), st.just("now"), VALUES), STEPS),
        st.tuples(st.just("get_state")), st.tuples(st.just("set_state")), st.tuples(st.just("serialize")),
    )
    started = [("setup", 0.0), ("enter",), ("exit",)]
    return st.tuples(st.booleans(), st.lists(one, min_size=1, max_size=25)).map(
        lambda p: (started if p[0] else []) + p[1])


def _run_child(fmu_config, sequence, tmp):
    config = dict(fmu_config, calls=[list(c) for c in sequence])
    (tmp / "config.json").write_text(json.dumps(config))
    for f in ("result.json", "trace"):
        (tmp / f).unlink(missing_ok=True)
    proc = subprocess.run([sys.executable, __file__, str(tmp / "config.json"), str(tmp / "result.json"),
                           str(tmp / "trace")], capture_output=True, timeout=TIMEOUT)
    trace = (tmp / "trace").read_text().splitlines() if (tmp / "trace").exists() else []
    assert proc.returncode == 0, (f"the child died (status {proc.returncode}) during "
                                  f"{trace[-1] if trace else 'startup'}: {proc.stderr.decode()[-500:]}")
    return json.loads((tmp / "result.json").read_text())


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(sequence=calls())
@example(sequence=[("setup", 0.0), ("enter",), ("exit",), ("step", "now", 1e200)])  # a huge but finite step
@example(sequence=[("setup", 0.0), ("enter",), ("exit",), ("set_real", [0], [1e300]), ("step", "now", 10.0),
                   ("step", "now", 10.0)])
def test_random_fmi_calls_never_crash_and_accepted_steps_give_finite_outputs(fmu_config, tmp_path, sequence):
    for record in _run_child(fmu_config, sequence, tmp_path):
        assert record["status"] in range(5), record
        if record["op"] == "step" and record["status"] <= 1:
            assert record["get_status"] <= 1, record
            assert all(math.isfinite(y) for y in record["outputs"]), \
                f"{record['call']} was accepted but gave outputs {record['outputs']}"
