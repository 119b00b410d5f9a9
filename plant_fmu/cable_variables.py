"""The plant FMU's variable table: each variable's causality, variability, description and place in the descriptor.

Standard library and pythonfmu only (imported flat inside the FMU, beside ``cable_fmu.py``).
"""
from pythonfmu import Fmi2Causality, Fmi2Variability
from pythonfmu.enums import Fmi2Initial

from cable_core import ROWS
from cable_descriptor import PARAMETERS
from cable_state import parameter_names

DESCRIPTIONS = {"m_c": "mass of one cable section", "k": "spring stiffness",
                "g": "gravitational acceleration", "c": "viscous damping between neighbouring masses"}


def positions(n):
    """name -> ("z", position in a buffer, is an input) or ("par", index in the parameters).

    z = [y (0..n-1), v (n..2n-1), u (2n), d (2n+1..3n), 1]
    """
    m = ROWS(n)
    where = {"u": ("z", m, True)}
    for i in range(n):
        where[f"y{i + 1}"] = ("z", i, False)
        where[f"v{i + 1}"] = ("z", n + i, False)
        where[f"d{i + 1}"] = ("z", m + 1 + i, True)
    for k, name in enumerate(parameter_names(n)):
        where[name] = ("par", k, False)
    return where


def variable_table(n):
    """``(name, causality, variability, initial, description)`` of every variable, in valueReference order."""
    cont, fixed = Fmi2Variability.continuous, Fmi2Variability.fixed
    rows = [("u", Fmi2Causality.input, cont, None, "force u_f = k*y0 through the first spring")]
    rows += [(f"y{i + 1}", Fmi2Causality.output, cont, Fmi2Initial.calculated, f"position of mass {i + 1} (measured)")
             for i in range(n)]
    rows += [(f"v{i + 1}", Fmi2Causality.local, cont, Fmi2Initial.calculated,
              f"velocity of mass {i + 1} (for plotting; not a measurement)") for i in range(n)]
    rows += [(name, Fmi2Causality.parameter, fixed, Fmi2Initial.exact, DESCRIPTIONS[name]) for name in PARAMETERS]
    rows += [(f"y{i + 1}_start", Fmi2Causality.parameter, fixed, Fmi2Initial.exact, f"initial position of mass {i + 1}")
             for i in range(n)]
    rows += [(f"v{i + 1}_start", Fmi2Causality.parameter, fixed, Fmi2Initial.exact, f"initial velocity of mass {i + 1}")
             for i in range(n)]
    rows += [(f"d{i + 1}", Fmi2Causality.input, cont, None, f"external disturbance force on mass {i + 1} (eta)")
             for i in range(n)]
    return rows
