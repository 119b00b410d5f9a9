"""The project's small exception hierarchy."""

LINE = 10_000  # the longest problem line printed; the middle of a longer one is cut out


def cut_line(line: str, limit: int = LINE) -> str:
    """``line`` kept readable: its middle cut out when it is longer than ``limit`` (its end, which
    says what is allowed, stays)."""
    if not isinstance(line, str) or len(line) <= limit:
        return line
    head, tail = limit * 2 // 3, limit // 3
    return f"{line[:head]} ... [{len(line) - head - tail:,} characters cut] ... {line[-tail:]}"


class CosimError(RuntimeError):
    """A co-simulation failed: an FMI call returned an error, the loop diverged, ...

    The CLI prints it as one line and exits with status 1.

    Parameters
    ----------
    message : str
        One line saying what failed, where (the FMI call, the time) and why.
    """


class ScenarioError(ValueError):
    """A scenario (file, --set override or option) is invalid.

    ``problems`` holds every problem found, one line each, naming the key, the
    value and what is allowed. The CLI prints them and exits with status 2; nothing
    has been written.

    Parameters
    ----------
    problems : str or list of str
        One problem, or every problem found.

    Attributes
    ----------
    problems : list of str
        Every problem, one line each.
    """

    def __init__(self, problems):
        if isinstance(problems, str):
            problems = [problems]
        self.problems = [cut_line(p) for p in problems]
        super().__init__("; ".join(self.problems))


class WorkerUnfit(RuntimeError):
    """A sweep's worker cannot do its part of a run (data that did not travel with the task, no FMU,
    a module it cannot import): the run is lost and a resume runs it again, it has not failed."""
