"""Child process of tests/test_fmu_standard.py: the plant FMU in fmpy, interrupted at random.

    python fmpy_interrupt_child.py FMU_DIR WANT

A timer (SIGALRM every 100 us) runs a handler that raises ``KeyboardInterrupt`` whenever
it finds the FMU's model (cable_fmu.py) on the stack, and only counts otherwise; SIGINT,
which the launcher raises again after an interrupted call, gets the same handler. After a
few warm-up steps the run
steps (mostly through the launcher's C step, every fourth step and every read of m_c
through the model, and every 50 steps a state round trip through bytes) until WANT
interrupts were raised inside the model. A call refused as "interrupted" is retried:
it must have had no effect. Then the same number of steps runs again without the timer.
Prints one JSON line: the two runs' rows (as float hex), and the counts.
"""
import json
import math
import signal
import sys

from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE

# steps before the timer starts (the propagators for both step sizes are computed by then),
# at least and at most this many steps in all
WARM_UP, MIN_STEPS, MAX_STEPS = 4, 2000, 200000


def main(fmu_dir: str, want: int) -> dict:
    md = read_model_description(f"{fmu_dir}/modelDescription.xml")
    vr = {v.name: v.valueReference for v in md.modelVariables}
    n = sum(1 for name in vr if name[0] == "y" and name[1:].isdigit())
    outputs = [vr[f"y{i + 1}"] for i in range(n)] + [vr[f"v{i + 1}"] for i in range(n)]
    count = {"raised_in_model": 0, "sigint": 0, "interrupted_messages": 0, "retries": 0, "fatal": 0}
    messages = []

    def on_log(env, name, status, category, message):
        text = message.decode()
        messages.append(text)
        count["interrupted_messages"] += "interrupted" in text
        count["fatal"] += status == 4

    callbacks = fmi2CallbackFunctions()
    callbacks.logger = fmi2CallbackLoggerTYPE(on_log)

    def handler(signum, frame):
        if signum == signal.SIGINT:
            count["sigint"] += 1
        f = frame
        while f is not None:
            if f.f_code.co_filename.endswith("cable_fmu.py"):
                count["raised_in_model"] += 1
                raise KeyboardInterrupt
            f = f.f_back

    i_now = [0]

    def retry(fn, *args):
        """fn(*args); a call refused as interrupted had no effect, so it is made again."""
        while True:
            before = len(messages)
            try:
                return fn(*args)
            except FMICallException as e:
                if e.status == 3 and any("interrupted; the call had no effect" in m for m in messages[before:]):
                    count["retries"] += 1
                    continue
                raise RuntimeError(f"{e} after {i_now[0]} steps: {messages[before:]}") from None

    def run(name, steps, timer):
        slave = FMU2Slave(guid=md.guid, unzipDirectory=fmu_dir, modelIdentifier=md.coSimulation.modelIdentifier,
                          instanceName=name)
        slave.instantiate(callbacks=callbacks)
        slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()
        slave.exitInitializationMode()
        rows, t, i = [], 0.0, 0
        i_now[0] = 0
        while (steps is None and (count["raised_in_model"] < want or i < MIN_STEPS) and i < MAX_STEPS) or \
                (steps is not None and i < steps):
            if timer and i == WARM_UP:  # the model has its two propagators by now
                signal.setitimer(signal.ITIMER_REAL, 1e-4, 1e-4)
            h = 2e-3 if i % 4 == 3 else 1e-3
            retry(slave.setReal, [vr["u"], vr["d1"]], [0.5 * math.sin(0.01 * i), 0.1 * math.cos(0.013 * i)])
            retry(slave.doStep, t, h)
            t += h
            row = retry(slave.getReal, outputs) + retry(slave.getReal, [vr["m_c"]])
            if i % 50 == 49:
                state = retry(slave.getFMUstate)
                data = retry(slave.serializeFMUstate, state)
                again = retry(slave.deSerializeFMUstate, data)
                retry(slave.setFMUstate, again)
                slave.freeFMUstate(state)
                slave.freeFMUstate(again)
            rows.append([v.hex() for v in row])
            i += 1
            i_now[0] = i
        signal.setitimer(signal.ITIMER_REAL, 0, 0)
        slave.terminate()
        slave.freeInstance()
        return rows

    signal.signal(signal.SIGALRM, handler)
    signal.signal(signal.SIGINT, handler)
    interrupted = run("interrupted", None, True)
    counts = dict(count)
    clean = run("clean", len(interrupted), False)
    return {"interrupted": interrupted, "clean": clean, **counts}


if __name__ == "__main__":
    print(json.dumps(main(sys.argv[1], int(sys.argv[2]))))
