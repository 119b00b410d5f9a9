"""What a compliance run found: problems, per-check results, and the text and JSON reports."""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field

from ..errors import cut_line

PASSED, FAILED, SKIPPED = "passed", "failed", "skipped"


@dataclass(frozen=True)
class Problem:
    """One problem: the check that found it, where (XML line, or FMI call and arguments), and what."""

    check: str
    location: str
    message: str

    def __post_init__(self):
        # what an FMU names (a variable, a zip entry, an attribute's value) may be megabytes long
        object.__setattr__(self, "location", cut_line(self.location))
        object.__setattr__(self, "message", cut_line(self.message))

    def line(self) -> str:
        return f"{self.check}: {self.location}: {self.message}"


@dataclass
class CheckResult:
    """The outcome of one check. A skipped check says why in ``note``."""

    name: str
    problems: list[Problem] = field(default_factory=list)
    skipped: bool = False
    note: str = ""
    seconds: float = 0.0
    exports: list | None = None  # what a child found in a binary whose symbols cannot be read statically

    @property
    def status(self) -> str:
        if self.problems:
            return FAILED
        return SKIPPED if self.skipped else PASSED


@dataclass
class Report:
    fmu: str
    results: list[CheckResult] = field(default_factory=list)

    @property
    def problems(self) -> list[Problem]:
        return [p for r in self.results for p in r.problems]

    @property
    def compliant(self) -> bool:
        return not self.problems

    def counts(self) -> dict:
        statuses = [r.status for r in self.results]
        return {"checks": len(statuses), PASSED: statuses.count(PASSED), FAILED: statuses.count(FAILED),
                SKIPPED: statuses.count(SKIPPED), "problems": len(self.problems)}

    def summary(self) -> str:
        c = self.counts()
        verdict = "compliant" if self.compliant else "NOT compliant"
        return (f"{c['checks']} checks: {c[PASSED]} passed, {c[FAILED]} failed ({c['problems']} problems), "
                f"{c[SKIPPED]} skipped: {self.fmu} is {verdict}")


def to_text(report: Report) -> str:
    """One line per check, one indented line per problem (``location: message``), the summary last."""
    lines = [f"cosim validate {report.fmu}"]
    labels = {PASSED: "ok  ", FAILED: "FAIL", SKIPPED: "skip"}
    for r in report.results:
        head = f"{labels[r.status]}  {r.name}"
        if r.note:
            head += f" ({r.note})"
        lines.append(head)
        lines += [" ".join(f"        {p.location}: {p.message}".split("\n")) for p in r.problems]
    lines.append(report.summary())
    return "\n".join(lines) + "\n"


def to_json(report: Report) -> str:
    return json.dumps(to_dict(report), indent=2) + "\n"


def to_dict(report: Report) -> dict:
    """The report as plain data: what ``--report FILE.json`` holds."""
    return {
        "fmu": report.fmu,
        "compliant": report.compliant,
        "summary": report.counts(),
        "checks": [{"name": r.name, "status": r.status, "note": r.note, "seconds": round(r.seconds, 3),
                    "problems": [asdict(p) for p in r.problems]} for r in report.results],
        "problems": [asdict(p) for p in report.problems],
    }


def render(report: Report, path) -> str:
    """The report in the format ``path``'s extension asks for: JSON for ``.json``, text otherwise."""
    return to_json(report) if str(path).lower().endswith(".json") else to_text(report)
