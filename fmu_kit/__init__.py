"""The FMU machinery below both FMUs: the C launcher, the runtime bundler, the FMI glue and the generic build steps.

:mod:`fmu_kit.launcher` (the C launcher that carries a Python runtime, so hosts without Python
load the FMU), :mod:`fmu_kit.runtime_bundle` (that runtime), :mod:`fmu_kit.fmi_modes` (the
call-order table), :mod:`fmu_kit.fmi_slave` (the base slave both FMUs derive from) and
:mod:`fmu_kit.build` (the generic build steps and the version). It knows no model: the plant
(:mod:`plant_fmu`) and the controller (:mod:`controller_fmu`) pass theirs. Standard library only
here: this file is shipped inside the controller FMU with the glue.
"""
