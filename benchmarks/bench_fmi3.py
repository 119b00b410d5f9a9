"""The FMI 3.0 plant FMU in a bare C host beside a C FMI 3.0 FMU (issue 26; target: at most 5x).

Run: ``python benchmarks/bench_fmi3.py --reference-fmus DIR [--runs 3]``, DIR a checkout of
modelica/Reference-FMUs (BSD-2; default ``$REFERENCE_FMUS``). Its StateSpace model (x' = A x + B u,
y = C x + D u, three states, inputs and outputs as Float64 arrays, fixed Euler step 1e-3 s) is
compiled as an FMI 3.0 co-simulation FMU with the machine's C compiler; ``CableFmu3.fmu`` (N = 3)
comes from the cache (``cosim build --fmi 3``). ``tests/c_host/host3.c`` steps both in one process
(``compare``: fmi3SetFloat64(u) + fmi3DoStep + fmi3GetFloat64(y) per step, best of 31 rounds of
20 000 steps, h = 1e-3 s) in an environment with only PATH; the ratio is the figure, the
nanoseconds vary with the machine and its load. Without a checkout it says so and exits 0.
"""
from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TARGET = 5.0


def _reference_fmu(checkout: Path, cc: list[str], dest: Path) -> tuple[Path, str]:
    """StateSpace as an extracted FMI 3.0 FMU in ``dest``, and its instantiation token."""
    (dest / "binaries" / "x86_64-linux").mkdir(parents=True)
    (dest / "resources").mkdir()
    xml = (checkout / "StateSpace" / "FMI3.xml").read_text()
    (dest / "modelDescription.xml").write_text(xml)
    subprocess.run([*cc, "-shared", "-fPIC", "-O2", "-DFMI_VERSION=3", "-DFMI3_OVERRIDE_FUNCTION_PREFIX",
                    "-I", str(checkout / "include"), "-I", str(checkout / "StateSpace"), "-o",
                    str(dest / "binaries" / "x86_64-linux" / "StateSpace.so"), str(checkout / "src" / "fmi3Functions.c"),
                    str(checkout / "src" / "cosimulation.c"), str(checkout / "StateSpace" / "model.c")], check=True)
    return dest, re.search(r'instantiationToken="([^"]+)"', xml).group(1)


def compare(checkout: Path, runs: int = 3) -> dict:
    """``{"ours_ns": [...], "theirs_ns": [...], "ratios": [...]}``: per run, ns per step of CableFmu3 and StateSpace."""
    from cosim.fmu_cache import ensure_fmu3
    from fmu_kit.launcher import find_compiler

    cc = find_compiler()
    fmu = ensure_fmu3(3)
    found = {"ours_ns": [], "theirs_ns": [], "ratios": []}
    with tempfile.TemporaryDirectory(prefix="bench_fmi3_") as tmp:
        tmp = Path(tmp)
        host = tmp / "host3"
        subprocess.run([*cc, "-O2", "-Wall", "-I", str(ROOT / "fmu_kit" / "fmi3"), "-o", str(host),
                        str(ROOT / "tests" / "c_host" / "host3.c"), "-ldl", "-lm"], check=True)
        with zipfile.ZipFile(fmu) as z:
            z.extractall(tmp / "cable")
        xml = (tmp / "cable" / "modelDescription.xml").read_text()
        token = re.search(r'instantiationToken="([^"]+)"', xml).group(1)
        other, other_token = _reference_fmu(checkout, cc, tmp / "statespace")
        for _ in range(runs):
            out = subprocess.run([str(host), str(tmp / "cable"), "CableFmu3", token, "2", "3", "3", "compare",
                                  str(other), "StateSpace", other_token, "9:3", "10", "3"],
                                 env={"PATH": "/usr/bin:/bin"}, capture_output=True, text=True, check=True).stdout
            ours, theirs = map(float, re.search(r"ns_per_step (\S+) (\S+)", out).groups())
            found["ours_ns"].append(ours)
            found["theirs_ns"].append(theirs)
            found["ratios"].append(ours / theirs)
    return found


def has_checkout(checkout) -> bool:
    return checkout is not None and (Path(checkout) / "StateSpace" / "model.c").is_file()


def report(found: dict, indent: str = "") -> None:
    for ours, theirs, ratio in zip(found["ours_ns"], found["theirs_ns"], found["ratios"]):
        print(f"{indent}C host, per step: CableFmu3 (N = 3) {ours:.1f} ns, Reference-FMUs StateSpace (C) "
              f"{theirs:.1f} ns: {ratio:.2f}x")
    worst = max(found["ratios"])
    print(f"{indent}ratio {min(found['ratios']):.2f}x-{worst:.2f}x (target <= {TARGET:g}x): "
          f"{'met' if worst <= TARGET else 'NOT met'}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reference-fmus", type=Path, default=os.environ.get("REFERENCE_FMUS"),
                    help="a checkout of modelica/Reference-FMUs (default: $REFERENCE_FMUS)")
    ap.add_argument("--runs", type=int, default=3, help="runs of the host (each prints its best of 31 rounds)")
    args = ap.parse_args()
    if not has_checkout(args.reference_fmus):
        print("skipped: no Reference-FMUs checkout (give --reference-fmus DIR or set $REFERENCE_FMUS)")
        return 0
    report(compare(args.reference_fmus, args.runs))
    return 0


if __name__ == "__main__":
    sys.exit(main())
