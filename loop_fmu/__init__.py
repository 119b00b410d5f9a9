"""The closed loop, plant and controller, as one FMI 2.0 co-simulation FMU: ``CableLoop.fmu`` (issue 24).

:mod:`loop_fmu.slave` is the pythonfmu slave: each step samples the controller FMU's slave
(:class:`controller_fmu.slave.CableController`, held inside) and takes the plant's exact step
(:mod:`plant_fmu.cable_core`), with the controller's output reaching the plant one step later
(``input_delay = 1``). :mod:`loop_fmu.build` builds it with :mod:`fmu_kit`'s build steps,
launcher and runtime, as the plant and controller FMUs are built.
"""
