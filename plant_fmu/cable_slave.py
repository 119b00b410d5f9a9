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
  with a message (see plant_fmu/launcher/README.md, "Interrupts").
* After each run the wrapper releases a reference to this module's namespace that it never
  took. ``cable_fmu.py``'s classes, which it leaks, used to hide that; here each run first
  adds one reference that is never released (``_held``), and the FMU's launcher adds one
  more, for a run cut short before that line.
"""
globals().setdefault("_held", []).append(globals())
from cable_fmu import CableFmu  # noqa: E402,F401 (the last statement, see above)
