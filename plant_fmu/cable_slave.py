"""pythonfmu's entry module of the plant FMU (``resources/slavemodule.txt`` names it): the model class only.

pythonfmu's wrapper (0.7.0) imports this module, then runs its source once more, in a fresh
namespace, to find the ``Fmi2Slave`` class; it does so at every ``fmi2Instantiate``. Two
faults of that second run shape this file:

* If the run raises (a ``KeyboardInterrupt``, an exception from a profile or trace hook),
  the wrapper carries on with the exception set, cannot read ``__mro__`` of the first class
  it finds in the namespace, and dereferences NULL: the host crashes. Run on
  ``cable_fmu.py`` itself, any of its classes or imported enums would be found. Here the
  class is bound by the last statement, after which only the return runs, so a run cut
  short binds no class, and the wrapper fails cleanly: ``fmi2Instantiate`` returns NULL
  with a message (see fmu_kit/launcher/README.md, "Interrupts").
* At each ``fmi2Instantiate`` the wrapper releases a reference to this module's namespace
  that it never took (``Py_DECREF`` of the borrowed ``PyModule_GetDict``). The FMU's launcher
  takes one for it right after the call, whenever the module is imported by then, so also at
  the instantiation that imports it (``pay_for_namespace`` in fmu_kit/launcher/fastpath.c,
  ``tests/test_fmu_namespace.py``). ``_held`` keeps the namespace alive where a plain
  pythonfmu binary runs without the launcher; it pays for nothing (it is released with the
  module).
"""
globals().setdefault("_held", []).append(globals())
from cable_fmu import CableFmu  # noqa: E402,F401 (the last statement, see above)
