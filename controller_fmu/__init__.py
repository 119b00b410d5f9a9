"""The controller of :mod:`controller` as an FMI 2.0 co-simulation FMU (issue 14).

:mod:`controller_fmu.slave` is the pythonfmu slave, :mod:`controller_fmu.parameters` its parameter
table, :mod:`controller_fmu.build` builds the self-contained FMU with :mod:`fmu_kit`'s build
steps, runtime and launcher.
"""
