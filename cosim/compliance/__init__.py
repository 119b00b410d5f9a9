"""FMU compliance suite for FMI 2.0 co-simulation FMUs (``cosim validate``).

``archive`` reads the FMU's zip as untrusted input (bounded in entries and bytes, files
only, inside its folder); ``static`` checks the modelDescription and the binary without
running it (no binary from outside the extracted FMU is opened or loaded); ``dynamic``
drives the FMU through FMI calls, one check per child process (``child``, launched by
``suite``), so that a crash or a hang is a reported problem; ``report`` formats the
result as text or JSON.
"""
from .report import CheckResult, Problem, Report, render, to_json, to_text
from .suite import DEFAULT_TIMEOUT, UsageError, validate

__all__ = ["CheckResult", "Problem", "Report", "render", "to_json", "to_text", "DEFAULT_TIMEOUT",
           "UsageError", "validate"]
