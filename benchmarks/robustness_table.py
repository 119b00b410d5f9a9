"""Tracking over the mass and stiffness mismatch box, for the paper's law and its variants.

Run: ``python benchmarks/robustness_table.py``. Prints the Markdown tables of
``docs/robustness.md``: for the plant ``m_c = 0.1 r_m``, ``k = r_k`` with ``r_m, r_k`` in
``{0.7, 1.0, 1.3}`` and the controller's model at the nominal ``m_c = 0.1``, ``k = 1``, the
paper's scenario (h = 1e-3 s, 10 s, in process) gives max ``|e|`` for ``t >= 2 s``,
``|e(10 s)|``, the total variation of ``u`` over ``[8.5, 10] s`` and the peak ``|u|``.
"""
from __future__ import annotations

import argparse
import math

from cosim.loop.master import metrics
from cosim.commands.common import parse_overrides
from cosim.loop.runner import run_scenario
from cosim.scenario.load import load_scenario

RATIOS = (0.7, 1.0, 1.3)

#: name shown in the tables -> scenario overrides of the controller
CONTROLLERS = {
    "paper (28)": [],
    "equivalent": ["controller.law=equivalent"],
    "equivalent, omega = p = 7, lambda_r = 10": [
        "controller.law=equivalent", "controller.omega=7", "controller.p=7", "controller.reach_rate=10"],
    "adaptive, omega = p = 5": ["controller.law=equivalent", "controller.adaptive=true"],
    "adaptive, omega = p = 7, lambda_r = 10": [
        "controller.law=equivalent", "controller.adaptive=true", "controller.omega=7", "controller.p=7",
        "controller.reach_rate=10"],
}

METRICS = (
    ("max_abs_error_after_transient", "max |e| for t >= 2 s [m]"),
    ("final_abs_error", "|e(10 s)| [m]"),
    ("u_total_variation_late", "TV(u) on [8.5, 10] s [N]"),
    ("peak_abs_u", "peak |u| [N]"),
)


def run_case(r_m: float, r_k: float, overrides: list[str], m_c: float = 0.1, k: float = 1.0) -> dict:
    """Metrics of one closed-loop run of the paper's scenario on a mismatched plant."""
    scenario = load_scenario(None, {
        "plant.m_c": m_c * r_m, "plant.k": k * r_k, "controller.model.m_c": m_c, "controller.model.k": k,
        "simulation.backend": "inprocess", **parse_overrides(overrides)})
    try:
        return metrics(run_scenario(scenario))
    except Exception as exc:  # a diverged run is a table entry, not a crash
        return {"error": str(exc)}


def table(results: dict, key: str, title: str) -> str:
    names = list(CONTROLLERS)
    lines = [f"**{title}**", "", "| m_c x | k x | " + " | ".join(names) + " |",
             "|---|---|" + "---|" * len(names)]
    for r_m in RATIOS:
        for r_k in RATIOS:
            cells = []
            for name in names:
                m = results[name, r_m, r_k]
                v = m.get(key)
                cells.append("diverged" if v is None or not math.isfinite(v) else f"{v:.2g}")
            lines.append(f"| {r_m} | {r_k} | " + " | ".join(cells) + " |")
    worst = []
    for name in names:
        vals = [results[name, a, b].get(key) for a in RATIOS for b in RATIOS]
        worst.append("diverged" if any(v is None or not math.isfinite(v) for v in vals) else f"{max(vals):.2g}")
    lines.append("| **worst** | | " + " | ".join(f"**{w}**" for w in worst) + " |")
    return "\n".join(lines)


def main() -> None:
    argparse.ArgumentParser(description=__doc__.splitlines()[0]).parse_args()
    results = {(name, r_m, r_k): run_case(r_m, r_k, ov)
               for name, ov in CONTROLLERS.items() for r_m in RATIOS for r_k in RATIOS}
    print("\n\n".join(table(results, key, title) for key, title in METRICS))


if __name__ == "__main__":
    main()
