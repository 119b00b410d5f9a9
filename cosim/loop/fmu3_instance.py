"""Thin FMI 3.0 co-simulation layer over fmpy, with :class:`~cosim.loop.fmu_instance.FmuInstance`'s interface.

The master names variables as the FMI 2.0 FMU does (``u``, ``y1..yN``, ``d2``, ``y1_start``);
here they are elements of the FMI 3.0 FMU's arrays (``y[0]`` is ``y1``). A port holds the arrays
its names fall in, in the order they first appear: when its names are those arrays whole and in
order (``u, d1..dN``; ``y1..yN, v1..vN``), the values go straight to ``fmi3SetFloat64`` /
``fmi3GetFloat64``; otherwise (the parameters, interleaved) they are scattered into the arrays'
current values first. The hot calls go to the ctypes functions with prebuilt arguments, as for FMI 2.0.
"""
from __future__ import annotations

import ctypes
import logging
import re
import shutil
from pathlib import Path

import numpy as np

from ..errors import CosimError
from .fmu_instance import STATUS, FmuInstance

log = logging.getLogger("cosim.fmu")
ELEMENT = re.compile(r"^([a-z]+)(\d+)(_start)?$")  # y2 -> element 1 of y


class Fmu3Instance(FmuInstance):
    """One instance of an FMI 3.0 co-simulation FMU (the plant's ``CableFmu3.fmu``)."""

    def __init__(self, fmu_path: str | Path, instance_name: str = "plant", logging_on: bool = False):
        from fmpy import extract, read_model_description
        from fmpy.fmi3 import FMU3Slave

        self.path = Path(fmu_path)
        try:
            self.md = read_model_description(str(self.path))
        except Exception as e:  # fmpy raises plain Exceptions for broken archives and XML
            raise CosimError(f"FMU {self.path}: cannot read modelDescription.xml ({e})") from None
        if self.md.coSimulation is None or not self.md.fmiVersion.startswith("3."):
            raise CosimError(f"FMU {self.path}: not an FMI 3.0 co-simulation FMU")
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.unzip_dir = extract(str(self.path))
        self.last_message = ""
        self._state = "new"
        try:
            self.slave = FMU3Slave(guid=self.md.guid, unzipDirectory=self.unzip_dir,
                                   modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=instance_name)
            self.slave.instantiate(loggingOn=logging_on, logMessage=self._on_log3)
        except Exception as e:
            shutil.rmtree(self.unzip_dir, ignore_errors=True)
            raise CosimError(f"FMU {self.path}: fmi3InstantiateCoSimulation failed ({self.last_message or e})") from None
        self._state = "instantiated"
        dll = ctypes.PyDLL(self.slave.dll._name)
        self._comp = ctypes.c_void_p(self.slave.component)
        self._set = dll.fmi3SetFloat64
        self._get = dll.fmi3GetFloat64
        self._do_step = dll.fmi3DoStep
        self._do_step.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_bool,
                                  ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
        for f in (self._set, self._get, self._do_step):
            f.restype = ctypes.c_int
        self._flags = (ctypes.c_bool * 3)()
        self._last = ctypes.c_double()
        self._flag_p = [ctypes.c_void_p(ctypes.addressof(self._flags) + k) for k in range(3)]
        self._last_p = ctypes.c_void_p(ctypes.addressof(self._last))

    def _on_log3(self, env, status, category, message):
        self._on_log(env, None, status, category, message)

    def _check(self, status: int, call: str) -> None:
        if status > 1:
            name = STATUS[status] if 0 <= status < len(STATUS) else str(status)
            detail = f": {self.last_message}" if self.last_message else ""
            raise CosimError(f"{call} returned fmi3{name}{detail}")

    def initialize(self, start_time: float, parameters: dict[str, float]) -> None:
        """Enter initialization mode, set parameters and start values, exit it (into Step Mode)."""
        self._call("fmi3EnterInitializationMode", self.slave.enterInitializationMode, None, start_time)
        self._state = "initializing"
        port = self.real_port(list(parameters))
        port.values[:] = [float(v) for v in parameters.values()]
        self.set_port(port)
        self._call("fmi3ExitInitializationMode", self.slave.exitInitializationMode)
        self._state = "stepping"

    def real_port(self, names) -> "ArrayPort":
        where = []
        for name in names:
            m = ELEMENT.match(name)
            array, index = (m.group(1) + (m.group(3) or ""), int(m.group(2)) - 1) if m else (name, 0)
            if array not in self.vars:
                raise CosimError(f"FMU {self.path} has no variable named {name}")
            where.append((array, index))
        arrays = list(dict.fromkeys(a for a, _ in where))
        sizes = [self._size(a) for a in arrays]
        return ArrayPort([self.vars[a].valueReference for a in arrays], sizes, arrays, where)

    def _size(self, name: str) -> int:
        shape = getattr(self.vars[name], "shape", None) or (1,)  # fmpy resolves the dimensions
        return int(np.prod(shape))

    def set_port(self, port: "ArrayPort") -> None:
        if not port.direct:
            self._raw(self._get, port, "fmi3GetFloat64")
            port.full[port.index] = port.values
        self._raw(self._set, port, "fmi3SetFloat64")

    def get_port(self, port: "ArrayPort") -> np.ndarray:
        self._raw(self._get, port, "fmi3GetFloat64")
        if not port.direct:
            port.values[:] = port.full[port.index]
        return port.values

    def _raw(self, fn, port, call):
        status = fn(self._comp, port.refs_p, port.n_refs, port.full_p, port.size)
        if status:
            self._check(status, call)

    def stepper(self, inputs: "ArrayPort", outputs: "ArrayPort"):
        """``step(t, h) -> outputs.values``: set the inputs, do one step, get the outputs (ports whole arrays)."""
        if not (inputs.direct and outputs.direct):
            raise CosimError("the stepping ports of an FMI 3.0 FMU must hold whole arrays, in order")
        set_, do_step, get, comp, check = self._set, self._do_step, self._get, self._comp, self._check
        in_refs, n_in_refs, in_vals, n_in = inputs.refs_p, inputs.n_refs, inputs.full_p, inputs.size
        out_refs, n_out_refs, out_vals, n_out = outputs.refs_p, outputs.n_refs, outputs.full_p, outputs.size
        e, t_, r = self._flag_p
        last, values = self._last_p, outputs.values

        def step(t, h):
            status = set_(comp, in_refs, n_in_refs, in_vals, n_in)
            if status:
                check(status, "fmi3SetFloat64")
            status = do_step(comp, t, h, True, e, t_, r, last)
            if status:
                check(status, f"fmi3DoStep(t={t!r}, h={h!r})")
            status = get(comp, out_refs, n_out_refs, out_vals, n_out)
            if status:
                check(status, "fmi3GetFloat64")
            return values

        return step


class ArrayPort:
    """FMI 3.0 value references of whole arrays and their values (``full``), with the port's
    elements ``values`` (the same buffer when the names are the arrays whole and in order)."""

    def __init__(self, refs, sizes, arrays, where):
        offsets = dict(zip(arrays, np.cumsum([0, *sizes[:-1]]).tolist()))
        self.index = np.array([offsets[a] + i for a, i in where], dtype=np.intp)
        self.refs = np.array(refs, dtype=np.uint32)
        self.full = np.zeros(int(sum(sizes)))
        self.direct = len(self.index) == len(self.full) and bool(np.all(self.index == np.arange(len(self.full))))
        self.values = self.full if self.direct else np.zeros(len(self.index))
        self.n_refs = ctypes.c_size_t(len(self.refs))
        self.size = ctypes.c_size_t(len(self.full))
        self.refs_p = ctypes.c_void_p(self.refs.ctypes.data)
        self.full_p = ctypes.c_void_p(self.full.ctypes.data)


def open_instance(fmu_path: str | Path, logging_on: bool = False) -> FmuInstance:
    """An :class:`FmuInstance` of an FMI 2.0 FMU, or an :class:`Fmu3Instance` of an FMI 3.0 one."""
    import zipfile

    try:
        with zipfile.ZipFile(fmu_path) as z:
            fmi3 = b'fmiVersion="3.' in z.read("modelDescription.xml")[:2000]
    except (OSError, KeyError, zipfile.BadZipFile):
        fmi3 = False  # FmuInstance says what is wrong with it
    return (Fmu3Instance if fmi3 else FmuInstance)(fmu_path, logging_on=logging_on)
