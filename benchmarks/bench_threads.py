"""Section 8 of benchmarks/run.py: 4 instances stepped by 1 and by 2 threads of one C host.

``python benchmarks/bench_threads.py [--steps N]`` runs it alone. tests/c_host/threads.c
(``bench``) times fmi2SetReal + fmi2DoStep + fmi2GetReal of every instance, 1 thread against
2, for the plant FMU and, in the same process and run, the first-order C FMU of
tests/third_party, in alternating rounds, the best of each kept. A busy machine lowers both
speed-ups, so only the side-by-side figure counts: the plant's gain from the second thread
against the C FMU's.
"""
from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
THIRD = ROOT / "tests" / "third_party"
BARE_ENV = {"PATH": "/usr/local/bin:/usr/bin:/bin"}


def first_order_fmu(cc: list[str], dest: Path) -> tuple[Path, str]:
    """tests/third_party's C FMU, compiled as tests/test_validate.py does, into ``dest``: (folder, GUID)."""
    (dest / "binaries" / "linux64").mkdir(parents=True)
    subprocess.run([*cc, "-shared", "-fPIC", "-O2", "-fvisibility=hidden", "-o",
                    str(dest / "binaries" / "linux64" / "FirstOrder.so"), str(THIRD / "first_order.c"), "-lm"],
                   check=True, capture_output=True)
    return dest, re.search(r'guid="([^"]+)"', (THIRD / "modelDescription.xml").read_text()).group(1)


def c_host_run(fmu, host: str, scenario: list[str], flags: tuple[str, ...] = (), first_order: bool = True) -> str | None:
    """The output of the C host ``tests/c_host/<host>`` (compiled with ``flags``) run bare on the extracted
    ``fmu`` (u in, y1..y3 out) with ``scenario`` and then, with ``first_order``, the first-order C FMU's
    arguments (folder, identifier, GUID, u, y); None without a C compiler."""
    from fmpy import read_model_description

    from fmu_kit import launcher

    cc = launcher.find_compiler()
    if cc is None:
        return None
    md = read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        with zipfile.ZipFile(fmu) as z:
            z.extractall(tmp / "fmu")
        second = []
        if first_order:
            other, guid2 = first_order_fmu(cc, tmp / "first_order")
            second = [str(other), "FirstOrder", guid2, "0", "1"]
        exe = tmp / "host"
        subprocess.run([*cc, "-O2", *flags, "-o", str(exe), str(ROOT / "tests" / "c_host" / host), "-ldl", "-lm"],
                       check=True, capture_output=True)
        run = subprocess.run([str(exe), str(tmp / "fmu"), md.coSimulation.modelIdentifier, md.guid, str(vr["u"]),
                              ",".join(str(vr[f"y{i}"]) for i in (1, 2, 3)), *scenario, *second],
                             env=BARE_ENV, capture_output=True, text=True, timeout=600)
    return run.stdout + run.stderr


def thread_speedup(fmu, instances: int = 4, steps: int = 100000) -> dict | None:
    """us per step of all ``instances`` with 1 and 2 threads, ours and the C FMU's; None without a compiler."""
    out = c_host_run(fmu, "threads.c", ["bench", str(instances), str(steps)], ("-pthread",))
    if out is None:
        return None
    m = re.search(r"^bench ours_1 (\S+) ours_2 (\S+) theirs_1 (\S+) theirs_2 (\S+)$", out, re.M)
    if not m:
        return {"error": out[-500:]}
    ours_1, ours_2, theirs_1, theirs_2 = map(float, m.groups())
    ours, theirs = ours_1 / ours_2, theirs_1 / theirs_2
    return {"instances": instances, "steps": steps, "ours_1_thread_us": ours_1, "ours_2_threads_us": ours_2,
            "first_order_1_thread_us": theirs_1, "first_order_2_threads_us": theirs_2,
            "ours_speedup": ours, "first_order_speedup": theirs,
            "speedup_ratio": ours / theirs, "gain_ratio": (ours - 1) / (theirs - 1) if theirs > 1 else None}


def report(t: dict) -> None:
    """Print section 8."""
    print(f"\n8. {t['instances']} instances stepped by 1 and by 2 threads of one C host (set + step + get, "
          f"us per step of all)")
    print(f"   ours {t['ours_1_thread_us']:.3f} -> {t['ours_2_threads_us']:.3f} us ({t['ours_speedup']:.2f}x); "
          f"first-order C FMU {t['first_order_1_thread_us']:.3f} -> {t['first_order_2_threads_us']:.3f} us "
          f"({t['first_order_speedup']:.2f}x)")
    gain = t["gain_ratio"]
    ok = gain is None or gain >= 0.9
    print(f"   our speed-up / theirs {t['speedup_ratio']:.2f}; gain over 1 thread, ours / theirs "
          f"{'n/a (theirs gained nothing)' if gain is None else f'{gain:.2f}'} "
          f"(target >= 0.90: {'ok' if ok else 'MISSED'})")


def main(argv=None) -> int:
    sys.path.insert(0, str(ROOT))
    from cosim.fmu_cache import ensure_fmu

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=100000, help="steps per round (default 100000)")
    args = ap.parse_args(argv)
    t = thread_speedup(ensure_fmu(3), steps=args.steps)
    if t is None:
        print("no C compiler: section 8 needs one for the host")
    elif "error" in t:
        print(f"section 8 failed: {t['error']}")
    else:
        report(t)
    return 0


if __name__ == "__main__":
    sys.exit(main())
