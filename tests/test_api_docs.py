"""The API reference: every public name documented in numpydoc form, and the pages build without a warning."""
import inspect
import os
import re
import subprocess
import sys
from pathlib import Path

import cosim

ROOT = Path(__file__).resolve().parents[1]
# a numpydoc parameter line: "name : type", "a, b : type", or a bare "name"
PARAM = re.compile(r"^(\*{0,2}\w+(?:\s*,\s*\*{0,2}\w+)*)\s*(?::.*)?$")


def sections(doc: str) -> dict:
    """``{title: [lines]}`` of a numpydoc docstring: a title is a line underlined by as many dashes."""
    lines = inspect.cleandoc(doc or "").splitlines()
    out, current = {}, None
    for i, line in enumerate(lines):
        under = lines[i + 1].strip() if i + 1 < len(lines) else ""
        if line.strip() and under and set(under) == {"-"} and len(under) == len(line.strip()):
            current = line.strip()
            out[current] = []
        elif current is not None and not (line.strip() and set(line.strip()) == {"-"}):
            out[current].append(line)
    return out


def parameters(body: list) -> list:
    """The names a Parameters section documents, in order (lines that are not indented)."""
    names = []
    for line in body:
        if line and not line[0].isspace():
            m = PARAM.match(line)
            assert m, f"not a numpydoc parameter line: {line!r}"
            names += [n.strip().lstrip("*") for n in m.group(1).split(",")]
    return names


def signature_names(func, drop_self=False) -> list | None:
    """The parameter names of ``func``, or None if it takes only ``*args, **kwargs`` (an inherited constructor)."""
    try:
        params = list(inspect.signature(func).parameters.values())
    except (TypeError, ValueError):
        return None
    if drop_self and params and params[0].name == "self":
        params = params[1:]
    if all(p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD) for p in params) and params:
        return None
    return [p.name for p in params]


def problems_of(name: str, obj) -> list:
    """What the numpydoc docstring of one public name lacks (empty: nothing)."""
    found = []

    def check_callable(where, func, doc, drop_self, needs_returns=True):
        s = sections(doc)
        wanted = signature_names(func, drop_self)
        if wanted is None:  # an inherited constructor: the documented parameters say what it takes
            if not parameters(s.get("Parameters", [])):
                found.append(f"{where}: no Parameters section")
        elif wanted and parameters(s.get("Parameters", [])) != wanted:
            found.append(f"{where}: Parameters documents {parameters(s.get('Parameters', []))}, "
                         f"the signature has {wanted}")
        if needs_returns and not "".join(s.get("Returns", [])).strip():
            found.append(f"{where}: no Returns section")

    if inspect.isclass(obj):
        init = obj.__init__ if "__init__" in vars(obj) else obj
        check_callable(name, init, obj.__doc__, drop_self="__init__" in vars(obj), needs_returns=False)
        for attr, member in vars(obj).items():
            if not attr.startswith("_") and inspect.isfunction(member):
                check_callable(f"{name}.{attr}", member, member.__doc__, drop_self=True)
    else:
        check_callable(name, obj, obj.__doc__, drop_self=False)
    return found


def test_every_public_name_has_a_numpydoc_docstring_with_parameters_and_returns():
    """Functions: Parameters naming every argument, and Returns. Classes: Parameters of the
    constructor; each public method: Parameters (if it takes any) and Returns."""
    assert cosim.__all__ == ["run", "Run", "sweep", "build_fmu", "validate", "Report", "CosimError",
                             "ScenarioError"]
    problems = [p for name in cosim.__all__ for p in problems_of(name, getattr(cosim, name))]
    assert problems == []


def test_the_docstring_check_finds_what_is_missing():
    def bare(a, b=1):
        """One line only."""

    def half(a, b=1):
        """Something.

        Parameters
        ----------
        a : int
            A.
        """

    class Thing:
        """A thing."""

        def __init__(self, x):
            self.x = x

        def get(self, y):
            """Get.

            Returns
            -------
            int
            """

    assert problems_of("bare", bare) == ["bare: Parameters documents [], the signature has ['a', 'b']",
                                         "bare: no Returns section"]
    assert problems_of("half", half) == ["half: Parameters documents ['a'], the signature has ['a', 'b']",
                                         "half: no Returns section"]
    assert problems_of("Thing", Thing) == ["Thing: Parameters documents [], the signature has ['x']",
                                           "Thing.get: Parameters documents [], the signature has ['y']"]


def test_the_api_reference_builds_with_warnings_as_errors(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run([sys.executable, "-W", "error", str(ROOT / "docs" / "api" / "make.py"), str(tmp_path / "html")],
                       capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300)
    assert r.returncode == 0 and r.stderr == "", r.stderr
    assert r.stdout.strip() == str(tmp_path / "html")
    page = (tmp_path / "html" / "cosim.html").read_text()
    for name in cosim.__all__:
        assert f'id="{name}"' in page, name
    # the numpydoc sections are rendered as sections, not as underlined text
    assert "<h6 id=\"parameters\">Parameters</h6>" in page and "----------" not in page.split("View Source")[0]
