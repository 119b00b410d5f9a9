"""The project's small exception hierarchy."""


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
        self.problems = list(problems)
        super().__init__("; ".join(self.problems))
