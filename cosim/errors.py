"""The project's small exception hierarchy."""


class CosimError(RuntimeError):
    """A co-simulation failed: an FMI call returned an error, the loop diverged, ..."""


class ScenarioError(ValueError):
    """A scenario (file, --set override or option) is invalid.

    ``problems`` holds every problem found, one line each, naming the key, the
    value and what is allowed.
    """

    def __init__(self, problems):
        if isinstance(problems, str):
            problems = [problems]
        self.problems = list(problems)
        super().__init__("; ".join(self.problems))
