"""The controller FMU's parameters: one table, and what their values mean.

:data:`PARAMETERS` names every parameter with its FMI type, unit and description: the scalar
fields of :class:`controller.ControllerConfig` (:func:`setting_parameters`, typed by their
annotations) and the loop's own (:data:`LOOP_PARAMETERS`). The functions turn values into a
``ControllerConfig`` and back (:func:`config_of`, :func:`config_values`), write and read the
``segments`` string, give the start values (the paper's, :func:`defaults`, or those of
``resources/controller_config.json``, :func:`read_config`) and the reference the parameters
describe (:func:`reference_rows`). The slave (:mod:`controller_fmu.slave`) and the build
(:mod:`controller_fmu.build`) both read this table.
"""
import json
import math
import os
import types
import typing
from dataclasses import fields
from typing import NamedTuple

from pythonfmu import Boolean, Integer, Real, String

from controller.config import ControllerConfig

CONFIG_FILE = "controller_config.json"


class Parameter(NamedTuple):
    """One parameter of the FMU: its FMI type, unit and description, and what its value may be."""

    kind: type  # Real, Integer, Boolean or String
    unit: str
    description: str
    inf_ok: bool = False  # a Real that may be +inf
    zero_is_none: bool = False  # a Real or Integer whose value 0 stands for the setting's None


# -- the parameters ------------------------------------------------------------------------------
# the FMI type of a ControllerConfig field's annotation (a field of any other type is no parameter)
KINDS = {bool: Boolean, str: String, int: Integer, float: Real}
# unit and description of each controller setting (the names and types come from ControllerConfig;
# sigma's and W's units depend on N: controller_fmu.build.unit_of)
SETTING_TEXT = {
    "law": ("", 'sliding-mode law: "sign" (27), "boundary_layer" (28) or "equivalent"'),
    "gains_form": ("", 'surface gains kappa of eq. (31): "printed" or "standard"'),
    "omega": ("1/s", "omega of eq. (31)"),
    "p": ("1/s", "p of eq. (31)"),
    "zeta": ("1", "zeta of eq. (31)"),
    "W": ("", "gain W of eqs. (27)-(28)"),
    "mu": ("", "boundary layer mu of eq. (28)"),
    "W_r": ("", "switching gain of the equivalent-control law"),
    "mu_r": ("", "layer width of the equivalent-control law; 0: mu_r_steps * W_r * h"),
    "mu_r_steps": ("1", "layer width in units of W_r h when mu_r = 0"),
    "estimator": ("", 'velocity estimator: "backward1", "backward2" or "observer"'),
    "observer_q": ("m2/s2", "observer: process-noise variance of each velocity per step"),
    "observer_r": ("m2", "observer: measurement-noise variance of each position"),
    "reach_rate": ("1/s", "equivalent law: rate lambda_r of the exponential reaching law"),
    "adaptive": ("", "equivalent law: maps at online estimates of k/m_c and 1/m_c"),
    "adapt_tau": ("s", "adaptive: forgetting time constant"),
    "adapt_prior": ("1", "adaptive: weight of the model's parameters, in samples"),
    "adapt_clip": ("1", "adaptive: estimates stay within [model / clip, model * clip]"),
    "robust": ("", "equivalent law: the robust variant (joint state, parameter and force estimate; docs/robust.md)"),
    "robust_noise": ("m", "robust: measurement-noise std the filter is built for, at least 1e-6 m (0: 1e-6 m)"),
    "robust_bandwidth": ("rad/s", "robust: bandwidth omega_b of the disturbance estimate"),
    "warmup": ("s", "robust: time after t0 during which the model's equilibrium input is held"),
    "learn": ("s", "robust: time after t0 from which k/m_c and 1/m_c are held (>= warmup)"),
    "transition": ("s", "robust: length of the planned transition onto the reference"),
    "settle": ("s", "robust: time after t0 from which the transition is back on F*"),
    "robust_gain_exponent": ("1", "robust: q, the surface's roots scale with (b_hat / b_0)^q where b_hat >= b_0"),
    "robust_gain_exponent_low": ("1", "robust: q where b_hat < b_0 (a heavier or softer cable; 0: robust_gain_exponent)"),
    "robust_root_scale_max": ("1", "robust: the largest factor (b_hat / b_0)^q on the surface's roots"),
    "robust_input_filter": ("rad/s", "robust: corner omega_u of the smoothing of the law's input (inf: none)"),
    "robust_force_band": ("Hz", "robust: f_0 of the force model's band, a ramp plus a sine of f_0 (0: a ramp only)"),
    "robust_band_bandwidth": ("rad/s", "robust: bandwidth omega_s of the band part of the force estimate"),
    "robust_onset_test": ("", "robust, with a band: correct the estimate once a sine's onset is recognised"),
    "input_delay": ("", "steps from the output u to the plant's input that the estimators account for "
                        "(1 in a Jacobi master such as libcosim or Ecos)"),
}


def setting_parameters() -> dict:
    """name -> :class:`Parameter` of every scalar field of :class:`controller.ControllerConfig`, in field order.

    The type follows the field's annotation (``bool``: Boolean, ``str``: String, ``int``: Integer,
    ``float`` or ``float | None``: Real; a tuple is no parameter). A field whose default is ``None`` is
    0 for None; a field whose rule accepts ``inf`` (``above(..., inf_ok=True)``) may be inf.
    """
    hints = typing.get_type_hints(ControllerConfig)
    out = {}
    for f in fields(ControllerConfig):
        hint = hints[f.name]
        # the annotation's type, without None
        kinds = {KINDS.get(t) for t in (set(typing.get_args(hint)) - {types.NoneType} or {hint})}
        if len(kinds) != 1 or None in kinds:
            continue
        rule = f.metadata.get("rule")
        unit, text = SETTING_TEXT.get(f.name, ("", f"controller setting {f.name} (ControllerConfig)"))
        out[f.name] = Parameter(kinds.pop(), unit, text, inf_ok=rule is not None and rule.ok(math.inf),
                                zero_is_none=f.default is None)
    return out


# the controller's settings: every scalar ControllerConfig field
CONFIG_PARAMETERS = setting_parameters()
# the controller's model of the plant, its sampling, its initial input, the reference, the actuator
LOOP_PARAMETERS = {
    "m_c": Parameter(Real, "kg", "the controller's model: mass of one cable section"),
    "k": Parameter(Real, "N/m", "the controller's model: spring stiffness"),
    "g": Parameter(Real, "m/s2", "the controller's model: gravitational acceleration"),
    "h": Parameter(Real, "s", "sampling period: the communication step the FMU must be stepped with"),
    "t0": Parameter(Real, "s", "time of sample n = 0 (t_n = t0 + n h)"),
    "u0": Parameter(Real, "N", "the input held before the first sample (initial.u): the output u after initialization"),
    "F0": Parameter(Real, "m", "reference F* before the first move"),
    "segments": Parameter(String, "", 'reference moves "t_start t_end F_end; ..." (rest-to-rest, [s] and [m])'),
    "u_max": Parameter(Real, "N", "actuator saturation |u| <= u_max (inf: none)", inf_ok=True),
    "du_max": Parameter(Real, "N/s", "actuator rate limit (inf: none)", inf_ok=True),
}
PARAMETERS = {**CONFIG_PARAMETERS, **LOOP_PARAMETERS}


def config_values(config) -> dict:
    """The setting parameters' values of a :class:`controller.ControllerConfig` (None as 0)."""
    return {name: (0 if par.kind is Integer else 0.0) if par.zero_is_none and getattr(config, name) is None
            else getattr(config, name) for name, par in CONFIG_PARAMETERS.items()}


def config_of(values) -> ControllerConfig:
    """The :class:`controller.ControllerConfig` of the setting parameters' ``values`` (0 as None)."""
    return ControllerConfig(**{name: None if par.zero_is_none and values[name] == 0.0 else values[name]
                               for name, par in CONFIG_PARAMETERS.items()})


def parameter_values(config, model, h, t0, u0, F0, segments, u_max=math.inf, du_max=math.inf) -> dict:
    """Every parameter's value: ``config``'s settings, ``model``'s ``m_c``, ``k``, ``g``, and the loop's.

    ``segments`` are the reference's moves ``[(t_start, t_end, F_end), ...]`` (:func:`format_segments`).
    """
    return {**config_values(config), "m_c": model.m_c, "k": model.k, "g": model.g, "h": h, "t0": t0, "u0": u0,
            "F0": F0, "segments": format_segments(segments), "u_max": u_max, "du_max": du_max}


def format_segments(segments):
    """``[(t_start, t_end, F_end), ...]`` as the ``segments`` string (floats written exactly)."""
    return "; ".join(" ".join(repr(float(v)) for v in seg) for seg in segments)


def parse_segments(text):
    """``"t_start t_end F_end; ..."`` -> ``[(t_start, t_end, F_end), ...]``; ``ValueError`` naming the bad part."""
    out = []
    parts = [p.strip() for p in str(text).split(";")]
    if parts == [""]:
        return out
    for i, part in enumerate(parts):
        words = part.replace(",", " ").split()
        try:
            values = tuple(float(v) for v in words)
        except ValueError:
            values = ()
        if len(values) != 3 or len(words) != 3:
            raise ValueError(f"segments = {text!r}: move {i + 1} ({part!r}) must be three numbers "
                             f"'t_start t_end F_end'")
        out.append(values)
    return out


def defaults():
    """The parameters' start values: the paper's scenario (section 4), as ``cosim run`` resolves it.

    The settings and the model are the defaults of ``ControllerConfig`` and ``CableParams``;
    the reference, step and start those of ``cosim.scenario.sections`` (which this package may not import).
    """
    from plant_fmu.cable_model import CableParams

    return parameter_values(ControllerConfig(), CableParams(), h=1e-3, t0=0.0, u0=0.0, F0=6.0,
                            segments=((1.0, 4.0, 2.0), (5.0, 8.0, 6.0)))


def read_config(resources):
    """``(n, start values)`` from ``resources/controller_config.json`` (3 masses and the defaults if absent)."""
    try:
        with open(os.path.join(resources or "", CONFIG_FILE)) as f:
            data = json.load(f)
        n = int(data["n_masses"])
        start = dict(data.get("start", {}))
    except (OSError, ValueError, KeyError, TypeError):
        n, start = 3, {}
    values = defaults()
    values.update({k: (float(v) if PARAMETERS[k].kind is Real and v in ("inf", "-inf") else v)
                   for k, v in start.items() if k in values})
    return n, values


def reference_rows(n, F0, segments, t0, h, last):
    """``(schedule, rows)``: the :class:`controller.Schedule` of the moves (``None`` if there is none) and
    ``F*, F*', ..., F*^(2N)`` on ``t_k = t0 + k h`` for ``k = 0..last``.

    The moves ``(t_start, t_end, F_end)`` start where the previous one ended (``F0`` first),
    as ``cosim``'s ``reference_grid`` reads ``reference.segments``.
    """
    import numpy as np
    from controller import Schedule

    if not segments:
        out = np.zeros((last + 1, 2 * n + 1))
        out[:, 0] = F0
        return None, out
    moves, F = [], F0
    for t_start, t_end, F_end in segments:
        moves.append((t_start, t_end, F, F_end))
        F = F_end
    with np.errstate(over="ignore"):  # Schedule also differentiates past 2N (unused)
        schedule = Schedule(tuple(moves), order=2 * n)
        return schedule, schedule.grid(t0, h, last, 2 * n)
