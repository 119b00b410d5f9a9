"""Build the API reference from the docstrings with pdoc: ``python docs/api/make.py [OUT]``.

Writes HTML pages into ``OUT`` (default ``docs/api/_build/``, which is not committed) and
prints the folder last. Every warning (a name in ``cosim.__all__`` that does not
resolve, a docstring pdoc cannot parse) is an error: the build fails, exit status 1.
The reference covers the public API, ``cosim.__all__`` (:mod:`cosim.api`, with the
errors of :mod:`cosim.errors`), not the internal modules.
"""
from __future__ import annotations

import sys
import warnings
from pathlib import Path

HERE = Path(__file__).resolve().parent
# the package and none of its submodules: the reference is cosim.__all__
MODULES = ("cosim", "!cosim.")
DOCFORMAT = "numpy"


def build(out: Path) -> list[Path]:
    """Render the reference into ``out``; returns the HTML pages written. Warnings raise."""
    import pdoc
    import pdoc.render

    import cosim

    for name in cosim.__all__:  # the lazily imported names, into cosim's namespace where pdoc looks
        getattr(cosim, name)
    pdoc.render.configure(docformat=DOCFORMAT, footer_text=f"cable-cosim {cosim.__version__}")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        pdoc.pdoc(*MODULES, output_directory=Path(out))
    return sorted(Path(out).rglob("*.html"))


if __name__ == "__main__":
    sys.path.insert(0, str(HERE.parents[1]))  # this source tree's cosim, whatever is installed
    target = Path(sys.argv[1]) if len(sys.argv) > 1 else HERE / "_build"
    try:
        build(target)
    except Warning as w:
        print(f"docs/api/make.py: error: {w}", file=sys.stderr)
        sys.exit(1)
    print(target)
