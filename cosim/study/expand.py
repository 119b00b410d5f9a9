"""From a spec to the list of runs: cases x grid x Monte Carlo samples, deterministic ids.

The list depends on the spec alone (no clock, no process-dependent hashing): the same
spec gives the same runs, in the same order, with the same ids, on any machine.
A run's id is a hash of its resolved overrides, so it names what the run computes.
"""
from __future__ import annotations

import hashlib
import itertools
import json
import math
import warnings
import zlib
from dataclasses import dataclass, fields, is_dataclass

import tomli_w

from ..errors import ScenarioError
from .spec import SweepSpec, round_sig

MAX_LISTED = 10  # per-run problems shown before "... and N more"


@dataclass(frozen=True, slots=True)  # no __dict__: a plan of 50 000 runs holds as many
class Run:
    """One closed-loop run of a sweep."""

    index: int
    run_id: str
    case: str          # the case label, "" without cases
    params: tuple      # ((key, value), ...): the varied values, in the spec's key order
    assignments: tuple  # ((key, value), ...): everything applied on top of the base scenario

    @property
    def overrides(self) -> tuple:
        """``("key=value", ...)``: the ``--set`` options that repeat the run with ``cosim run``."""
        return tuple(f"{k}={format_value(v)}" for k, v in self.assignments)

    def label(self) -> str:
        parts = ([f"case={self.case}"] if self.case else []) + [f"{k}={format_value(v)}" for k, v in self.params]
        return ", ".join(parts)


def format_value(value) -> str:
    """A value as TOML text, for people and ``cosim run --set key=value`` (which parses it back the same)."""
    return tomli_w.dumps({"v": value}).strip()[len("v = "):]


def run_id(assignments: dict) -> str:
    """12 hex digits of the SHA-256 of the run's overrides, keys sorted."""
    text = json.dumps(sorted(assignments.items()), separators=(",", ":"), allow_nan=True)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def samples(spec: SweepSpec) -> list[dict]:
    """The Monte Carlo draws, one dict per sample.

    Each parameter has its own stream seeded by ``(seed, crc32(key))``: adding or removing
    a parameter leaves the other parameters' draws unchanged.
    """
    import numpy as np

    if not spec.random:
        return []
    cols = {}
    for d in spec.random:
        rng = np.random.default_rng([spec.seed, zlib.crc32(d.key.encode())])
        n = spec.samples
        if d.dist == "uniform":
            v = rng.uniform(d.low, d.high, n)
        elif d.dist == "loguniform":
            v = np.exp(rng.uniform(math.log(d.low), math.log(d.high), n))
        else:  # normal, truncated to [low, high] by redrawing what falls outside
            lo = -math.inf if d.low is None else d.low
            hi = math.inf if d.high is None else d.high
            v = rng.normal(d.mean, d.std, n)
            for _ in range(100):
                out = (v < lo) | (v > hi)
                if not out.any():
                    break
                v[out] = rng.normal(d.mean, d.std, int(out.sum()))
            v = np.clip(v, lo, hi)
        cols[d.key] = [round_sig(float(x)) for x in v]
    return [{k: cols[k][i] for k in cols} for i in range(spec.samples)]


def pair(key: str, value, seen: dict) -> tuple:
    """``(key, value)``, the same tuple for every run that has it (same type and ``repr``: -0.0 is not 0.0)."""
    return seen.setdefault((key, type(value), repr(value)), (key, value))


def expand(spec: SweepSpec) -> tuple[Run, ...]:
    """Every run of ``spec``: cases (outermost), then the grid (first axis outermost), then samples."""
    fixed = dict(spec.set)
    cases = spec.cases or (None,)
    points = list(itertools.product(*[a.values for a in spec.grid]))
    draws = samples(spec) or [{}]
    keys = spec.varied_keys
    runs, pairs = [], {}
    for case in cases:
        for point in points:
            for draw in draws:
                varied = {}
                if case is not None:
                    varied.update(case.set)
                varied.update(zip([a.key for a in spec.grid], point))
                varied.update(draw)
                assignments = {**fixed, **varied}
                params = tuple(pair(k, varied[k], pairs) for k in keys if k in varied)
                runs.append(Run(index=len(runs), run_id=run_id(assignments), case=case.label if case else "",
                                params=params, assignments=tuple(pair(k, v, pairs) for k, v in assignments.items())))
    return tuple(runs)


def shared(scenario, seen: dict):
    """``scenario`` with each section that equals one already ``seen`` (same type, same ``repr``: -0.0
    is not 0.0) replaced by that one: runs that differ in a key or two share the rest, so the client
    holds about one section per run, not ten (sections are frozen)."""
    for f in fields(scenario):
        value = getattr(scenario, f.name)
        if is_dataclass(value) or isinstance(value, tuple):
            object.__setattr__(scenario, f.name, seen.setdefault((f.name, type(value), repr(value)), value))
    return scenario


def resolve(spec: SweepSpec, runs: tuple[Run, ...]) -> list:
    """The scenario of every run, checked in the parent before anything is written.

    Raises :class:`ScenarioError` naming each bad item (the ``[set]`` table, a case, a grid
    value, a Monte Carlo bound), or else each bad run, one line each.
    """
    from ..scenario.load import load_scenario

    def problems_of(overrides, where):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                load_scenario(spec.base, dict(overrides))
        except ScenarioError as e:
            return [f"{where}: {p}" for p in e.problems]
        return []

    fixed = list(spec.set)
    problems = problems_of(fixed, "set")
    if not problems:
        for c in spec.cases:
            problems += problems_of(fixed + list(c.set), f"case {c.label!r}")
        for i, a in enumerate(spec.grid):
            for v in a.values:
                problems += problems_of(fixed + [(a.key, v)], f"grid[{i}] {a.key} = {format_value(v)}")
        for i, d in enumerate(spec.random):
            bounds = [d.low, d.high] if d.dist != "normal" else [d.mean] + [b for b in (d.low, d.high) if b is not None]
            for v in bounds:
                problems += problems_of(fixed + [(d.key, v)], f"monte_carlo.param[{i}] {d.key} = {format_value(v)}")
    if problems:
        raise ScenarioError(list(dict.fromkeys(problems)))

    ids: dict[str, Run] = {}
    scenarios, bad, seen = [], [], {}
    for run in runs:
        if run.run_id in ids:
            bad.append(f"run {run.index} ({run.label()}) repeats run {ids[run.run_id].index}: "
                       "two runs with the same overrides")
            continue
        ids[run.run_id] = run
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                scenarios.append(shared(load_scenario(spec.base, dict(run.assignments)), seen))
        except ScenarioError as e:
            bad += [f"run {run.index} ({run.label()}): {p}" for p in e.problems]
    if bad:
        more = len(bad) - MAX_LISTED
        raise ScenarioError(bad[:MAX_LISTED] + ([f"... and {more} more problems like these"] if more > 0 else []))
    return scenarios
