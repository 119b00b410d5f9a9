"""Child process of tests/test_fmu_faults.py: one FMI call of the plant FMU in fmpy, failed at each Python call.

    python fmpy_fault_child.py FMU_DIR EXCEPTION CALL

CALL is ``instantiate``, ``reset``, ``setFMUstate``, ``deSerializeFMUstate`` or
``exitInitializationMode``; EXCEPTION is ``KeyboardInterrupt`` or ``RuntimeError``.

The child counts the Python function calls the FMU makes during CALL (a profile hook counts
every call of a function outside this file, fmpy and ctypes). Then, for each n up to that
count (REPEATS times each), it prepares an instance, makes CALL with a profile hook that
raises EXCEPTION at the FMU's n-th Python call, and notes what the host saw: the instance or
the call's status, the FMU's messages, the outputs after the call, whether a step still
works, and where the SIGINT handler ran (the launcher raises an interrupt again for this Python; the handler
raises KeyboardInterrupt, and counts whether it ran inside the FMU's logger callback, where
ctypes would print the exception and drop it). At the end, after a garbage collection (a
Python object freed twice would show there), a fresh instance steps as one made first.
Prints one JSON line.
"""
import ctypes
import faulthandler
import gc
import json
import os
import pathlib
import signal
import sys

import fmpy
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE

H, STEPS = 1e-3, 20
FATAL = 4  # fmi2Fatal
# each fault is made this often: a reference pythonfmu releases once too often would be gone by then
REPEATS = 3
# the host's frames (this file, fmpy, ctypes): the profile hook counts every other Python call
HOST_FILES = (__file__, os.path.dirname(fmpy.__file__), os.path.dirname(ctypes.__file__))


def main(fmu_dir: str, exception: str, call: str) -> dict:
    raised = {"KeyboardInterrupt": KeyboardInterrupt, "RuntimeError": RuntimeError}[exception]
    md = read_model_description(f"{fmu_dir}/modelDescription.xml")
    vr = {v.name: v.valueReference for v in md.modelVariables}
    outputs = [vr["y1"], vr["v1"]]
    uri = pathlib.Path(fmu_dir, "resources").as_uri().encode()
    log, sigint = [], {"host": 0, "logger": 0}

    def on_log(env, name, status, category, message):
        log.append((status, message.decode()))

    callbacks = fmi2CallbackFunctions()
    callbacks.logger = fmi2CallbackLoggerTYPE(on_log)

    def on_sigint(signum, frame):
        sigint["logger" if frame is not None and frame.f_code is on_log.__code__ else "host"] += 1
        raise KeyboardInterrupt

    signal.signal(signal.SIGINT, on_sigint)
    slave = FMU2Slave(guid=md.guid, unzipDirectory=fmu_dir, modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName="faults")

    def status_of(fn, *args):
        try:
            fn(*args)
            return 0
        except FMICallException as e:
            return e.status

    def step(t: float) -> bool:
        return status_of(slave.setReal, [vr["u"]], [0.5]) == 0 and status_of(slave.doStep, t, H) == 0

    def out() -> list:
        return [v.hex() for v in slave.getReal(outputs)]

    def instantiate(name: bytes):
        slave.component = slave.fmi2Instantiate(name, 1, md.guid.encode(), uri, callbacks, 0, 0)
        return slave.component

    def start(name: bytes, stepping: bool = True):
        """A new instance after setup, in initialization mode or (stepping) after two steps."""
        assert instantiate(name), log[-3:]
        slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()
        if stepping:
            slave.exitInitializationMode()
            assert step(0.0) and step(H)

    def free():
        slave.fmi2FreeInstance(slave.component)
        slave.component = None

    def trajectory(name: bytes) -> list:
        """The outputs after each of STEPS steps of a new instance, from t = 2H on."""
        start(name)
        rows = [out() for i in range(STEPS) if step((2 + i) * H)]
        free()
        return rows

    made = {}  # what the prepared call needs: a state two steps back, and its bytes

    def tidy(dead: bool):
        """Free the states prepare() and the call made (a dead instance takes no more calls), and the instance."""
        if not dead:
            for state in made.get("got", []) + [made[k] for k in ("state",) if k in made]:
                slave.freeFMUstate(state)
        free()

    def prepare():
        """The instance CALL is made on (none for instantiate); `t` is where it stands."""
        made.clear()
        if call == "instantiate":
            return
        start(b"prepared", stepping=call != "exitInitializationMode")
        made["t"] = 2 * H
        if call in ("setFMUstate", "deSerializeFMUstate"):
            made["state"] = slave.getFMUstate()
            made["bytes"] = slave.serializeFMUstate(made["state"])
            assert step(2 * H) and step(3 * H)
            made["t"] = 4 * H
        made["before"] = out()

    def make_call():
        """CALL: its status (0 if fmpy raised nothing), and the instance afterwards."""
        if call == "instantiate":
            return 0, instantiate(b"faults")
        if call == "reset":
            return status_of(slave.reset), slave.component
        if call == "setFMUstate":
            return status_of(slave.setFMUstate, made["state"]), slave.component
        if call == "deSerializeFMUstate":
            got = []
            status = status_of(lambda: got.append(slave.deSerializeFMUstate(made["bytes"])))
            made["got"] = got
            return status, slave.component
        return status_of(slave.exitInitializationMode), slave.component

    def profiled(n: int):
        """make_call() while a profile hook raises at the FMU's n-th Python call (n = 0: never)."""
        count = [0]

        def hook(frame, event, arg):
            if event == "call" and not frame.f_code.co_filename.startswith(HOST_FILES):
                count[0] += 1
                if count[0] == n:
                    raise raised(f"injected at call {n}")

        caught, status, instance = None, None, slave.component
        sys.setprofile(hook)
        try:
            status, instance = make_call()
        except BaseException as e:  # the interrupt the launcher raised again
            caught = type(e).__name__
        finally:
            sys.setprofile(None)
        return count[0], status, instance, caught

    def after(effect: bool) -> dict:
        """A usable instance after the call: its outputs, and whether it steps on (a call that
        had no effect is made again first where stepping needs it)."""
        if call == "instantiate":
            slave.setupExperiment(startTime=0.0)
            slave.enterInitializationMode()
            slave.exitInitializationMode()
            return {"steps": step(0.0)}
        if call == "reset":
            return {"steps": status_of(slave.setupExperiment, None, 0.0) == 0}
        outputs = out()
        if call == "exitInitializationMode":
            again = 0 if effect else status_of(slave.exitInitializationMode)
            return {"outputs": outputs, "steps": again == 0 and step(0.0)}
        # a state set: back at 2H; else (and for deSerializeFMUstate) where it was
        t = 2 * H if effect and call == "setFMUstate" else made["t"]
        return {"outputs": outputs, "steps": step(t)}

    clean = trajectory(b"clean")
    prepare()
    calls = profiled(0)[0]
    tidy(dead=False)
    records = []
    for n in [k for k in range(1, calls + 1) for _ in range(REPEATS)]:
        prepare()
        del log[:]
        seen = dict(sigint)
        counted, status, instance, caught = profiled(n)
        # the instance is gone after an fmi2Fatal (pythonfmu's, or the launcher's for an interrupt)
        dead = status == FATAL or any(s == FATAL or "gave up the instance" in m for s, m in log)
        record = {"n": n, "counted": counted, "status": status, "instance": bool(instance), "caught": caught,
                  "dead": dead, "sigint_host": sigint["host"] - seen["host"],
                  "sigint_logger": sigint["logger"] - seen["logger"], "messages": log[:],
                  "share_left": hasattr(sys, "_cable_launcher"),
                  "before": made.get("before")}
        if instance and not dead:
            record.update(after(status == 0 and caught is None))
        if instance:
            tidy(dead)
        records.append(record)
    gc.collect()
    fresh = trajectory(b"fresh")
    return {"calls": calls, "records": records, "clean": clean, "fresh": fresh}


if __name__ == "__main__":
    faulthandler.enable()
    print(json.dumps(main(*sys.argv[1:4])))
