"""Scenario files: TOML resolved into typed, frozen sections, every problem reported at once.

Values come from the paper's defaults, then the file, then CLI flags and ``{dotted key:
value}`` overrides. :func:`load_scenario` collects every problem it finds (unknown key,
wrong type, out-of-range value) and raises one :class:`~cosim.errors.ScenarioError`
holding them all, each naming the key, the value and what is allowed (:mod:`cosim.scenario.schema`).
"""
from __future__ import annotations

import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from controller import ControllerConfig
from plant_fmu.cable_model import CableParams, equilibrium

from ..loop.backends import REGISTRY, resolve_input_delay
from ..errors import ScenarioError
from .probe import MAGNITUDE, number_problems, out_of_range, time_grid_problems, whole_steps_problem
from .schema import DISTURBANCE_SCHEMA, MODEL_KEYS, check_table, merge
from .sections import Actuator, Disturbance, Initial, Noise, Reference, Simulation, table
from ..textfile import read_text

# the paper's closed-loop initial positions (section 4), y1..y3
PAPER_INITIAL_Y = (2.95, 4.95, 6.05)
# the CLI's named options, each a key of [simulation]
FLAGS = ("step", "stop", "backend", "open_loop")


@dataclass(frozen=True)
class Scenario:
    """Everything one closed-loop (or open-loop) run needs, in typed sections."""

    plant: CableParams = field(default_factory=CableParams)
    model: CableParams = field(default_factory=CableParams)   # the controller's belief (c = 0)
    initial: Initial = field(default_factory=Initial)
    reference: Reference = field(default_factory=Reference)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    simulation: Simulation = field(default_factory=Simulation)
    actuator: Actuator = field(default_factory=Actuator)        # between controller and plant
    noise: Noise = field(default_factory=Noise)
    disturbance: tuple = ()                                    # Disturbance, ...
    source: str = "paper defaults"

    @property
    def n(self) -> int:
        return self.plant.n

    @property
    def steps(self) -> int:
        return self.simulation.steps

    def to_dict(self) -> dict:
        """The resolved scenario as TOML-ready tables (written beside each run)."""
        ctrl = {k: v for k, v in table(self.controller).items() if v is not None}
        ctrl["model"] = {k: getattr(self.model, k) for k in MODEL_KEYS}
        out = {"plant": table(self.plant), "initial": table(self.initial), "reference": table(self.reference),
               "controller": ctrl, "simulation": table(self.simulation), "actuator": table(self.actuator),
               "noise": table(self.noise)}
        dist = []
        for d in self.disturbance:
            row = {k: v for k, v in table(d).items() if not (k == "file" and not v)}
            if row["stop"] == float("inf"):
                row.pop("stop")
            dist.append(row)
        if dist:
            out["disturbance"] = dist
        return out


def printable(path) -> str:
    """``path`` as text that any file or terminal takes: bytes that are not UTF-8 as ``\\xff``."""
    return os.fsencode(path).decode("utf-8", "backslashreplace")


def paper_defaults() -> dict:
    """The paper's closed loop (section 4) as nested tables: the sections' defaults."""
    return {
        "plant": table(CableParams()),
        "initial": {},
        "reference": table(Reference()),
        "controller": {**table(ControllerConfig()), "model": {}},
        "simulation": {k: v for k, v in table(Simulation()).items() if v is not None},
        "actuator": table(Actuator()),
        "noise": table(Noise()),
        "disturbance": [],
    }


def read_toml(path: Path, what: str) -> dict:
    """The tables of a TOML file; one clear :class:`ScenarioError` if it cannot be read or parsed."""
    text = read_text(path, f"{what} {path}: cannot be read ({{reason}})",
                     f"{what} {path}: not UTF-8 text (byte {{byte}} at offset {{offset}}); TOML files are UTF-8",
                     f"{what} {path}: holds a NUL character (at offset {{offset}}); expected a TOML text file")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"{what} {path}: not valid TOML ({e})")
    except (RecursionError, ValueError) as e:  # arrays nested too deeply; an integer of > 4300 digits
        raise ScenarioError(f"{what} {path}: not valid TOML ({type(e).__name__}: {e})")


def load_scenario(path: str | Path | None = None, overrides: dict[str, Any] | None = None, *,
                  tables: dict | None = None, source: str | None = None, **flags) -> Scenario:
    """Resolve a scenario: paper defaults, then the file at ``path``, then ``overrides`` and ``flags``.

    ``overrides`` maps dotted keys to values, e.g. ``{"controller.W": 3000.0}``.
    ``flags`` are the CLI's named options: ``step``, ``stop``, ``backend``, ``open_loop``
    (``None`` means not given). ``tables`` is a scenario given as TOML tables in place of
    the file (:func:`cosim.run`); file names in it are relative to the current folder.
    ``source`` names the scenario in ``scenario.toml`` (default: the path, or "paper defaults").
    """
    data = paper_defaults()
    problems: list[str] = []
    label = "paper defaults"
    if path is not None:
        path = Path(path)
        label = printable(path)
        merge(data, read_toml(path, "scenario file"), problems, base_dir=path.parent)
    elif tables is not None:
        label = "scenario tables"
        merge(data, tables, problems, base_dir=Path.cwd())
    for key, value in (overrides or {}).items():
        keys = key.split(".")
        if keys[0] == "disturbance":
            _override_disturbance(data, key, keys, value, problems)
            continue
        node = cur = {}
        for k in keys[:-1]:
            cur = cur.setdefault(k, {})
        cur[keys[-1]] = value
        merge(data, node, problems, base_dir=Path.cwd())
    for name in FLAGS:
        if flags.get(name) is not None:
            merge(data, {"simulation": {name: flags[name]}}, problems, base_dir=Path.cwd())
    if problems:
        raise ScenarioError(problems)
    return _resolve(data, label if source is None else source)


def _override_disturbance(data: dict, key: str, keys: list, value, problems: list) -> None:
    """``disturbance.<i>.<field> = value``: one field of the scenario's ``i``-th ``[[disturbance]]`` (from 0).

    Disturbances themselves are added in the scenario file; an override changes one that is
    there (a sweep varies the mass, amplitude or start of a force this way).
    """
    rows = data["disturbance"]
    if len(keys) != 3 or not keys[1].isdigit() or int(keys[1]) >= len(rows):
        problems.append(f"--set {key}: expected disturbance.<i>.<key> with i one of the scenario's "
                        f"{len(rows)} [[disturbance]] tables (from 0); disturbances are added in the scenario file")
        return
    checked = check_table(f"disturbance[{keys[1]}]", {keys[2]: value}, DISTURBANCE_SCHEMA, problems)
    if checked:
        if "file" in checked:
            checked["file"] = str((Path.cwd() / checked["file"]).resolve())
        rows[int(keys[1])].update(checked)


def _resolve(data: dict, source: str) -> Scenario:
    """The typed sections, after the checks that tie keys together and the defaults that depend on others."""
    problems = []
    sim = Simulation(**data["simulation"])
    init, n = data["initial"], data["plant"]["n"]
    grid = time_grid_problems(sim)
    problems += grid
    model_given = data["controller"].pop("model")
    # where each of the controller's model values was set, to name it in a message
    model_keys = {k: (f"controller.model.{k}" if k in model_given else f"plant.{k}") for k in MODEL_KEYS}
    for key in ("y", "v"):
        if key in init and len(init[key]) != n:
            problems.append(f"initial.{key} must hold plant.n = {n} values, got {init[key]!r}")
    for i, d in enumerate(data["disturbance"]):
        if d.get("mass", 1) > n:
            problems.append(f"disturbance[{i}].mass must be >= 1 and <= plant.n = {n}, got {d['mass']}")
        if d.get("kind") == "csv" and not d.get("file"):
            problems.append(f"disturbance[{i}].file is required for kind = \"csv\"")
        elif d.get("kind") == "csv" and not Path(d["file"]).is_file():
            problems.append(f"disturbance[{i}].file must be an existing CSV file, got {d['file']!r}")
    limits = REGISTRY[sim.backend].limits(sim)
    problems += limits
    # the run ends at the stop it is given: a whole number of steps (one problem of the grid at a time)
    whole = None if grid or limits else whole_steps_problem(sim.start, sim.stop, sim.step)
    problems += [whole] if whole else []
    sim, found = resolve_input_delay(sim, grid_ok=not grid)
    problems += found
    if problems:
        raise ScenarioError(problems)

    plant = CableParams(**data["plant"])
    reference = Reference(data["reference"]["F0"], tuple(tuple(s) for s in data["reference"]["segments"]))
    initial = _initial(init, plant, reference, sim)
    ctrl = data["controller"]
    # the robust variant's filter is built for the scenario's measurement noise unless told otherwise
    if ctrl.get("robust") is True and ctrl.get("robust_noise") is None:
        ctrl["robust_noise"] = float(data["noise"]["std"])
    # the controller's estimators account for the loop's input delay unless told otherwise
    if ctrl.get("input_delay") is None:
        ctrl["input_delay"] = int(sim.input_delay)
    controller = ControllerConfig(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in ctrl.items()})
    model = CableParams(n=n, c=0.0, **{k: model_given.get(k, getattr(plant, k)) for k in MODEL_KEYS})
    scenario = Scenario(plant=plant, model=model, initial=initial, reference=reference, controller=controller,
                        simulation=sim, actuator=Actuator(**data["actuator"]), noise=Noise(**data["noise"]),
                        disturbance=tuple(Disturbance(**d) for d in data["disturbance"]), source=source)
    problems = number_problems(scenario, model_keys)
    if problems:
        raise ScenarioError(problems)
    return scenario


def _initial(init: dict, plant: CableParams, reference: Reference, sim: Simulation) -> Initial:
    """The given initial state, completed: the paper's perturbed start for its closed loop, else the rest of F0."""
    y, v, u = init.get("y"), init.get("v"), init.get("u")
    if y is None:
        if plant.n == 3 and not sim.open_loop:
            y = PAPER_INITIAL_Y
        else:
            y = equilibrium(plant, reference.F0)[0]
    if v is None:
        v = [0.0] * plant.n
    if u is None:
        u = equilibrium(plant, reference.F0)[1] if sim.open_loop else 0.0
    y, v = tuple(float(x) for x in y), tuple(float(x) for x in v)
    # the rest state is derived from the plant: it must be of physical scale too
    rest = [*([] if "y" in init else y), *([] if "u" in init else [u])]
    if not all(abs(x) <= MAGNITUDE for x in rest):
        inputs = {f"plant.{k}": getattr(plant, k) for k in ("m_c", "k", "g")}
        raise ScenarioError(out_of_range("the cable's rest state at reference.F0",
                                         {**inputs, "reference.F0": reference.F0}))
    return Initial(y=y, v=v, u=u)
