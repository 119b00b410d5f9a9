"""Writing a run's folder: results.csv, metrics.json, the resolved scenario and figures.

Files are written into a hidden staging folder and moved into place at the end,
``metrics.json`` last: a folder with a ``metrics.json`` always holds a complete run.
"""
from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

import numpy as np


def default_out_dir(root: str | Path = "runs") -> Path:
    """A new folder under ``./runs/`` named by date and time."""
    root = Path(root)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    for i in range(1000):
        cand = root / (stamp if i == 0 else f"{stamp}-{i}")
        if not cand.exists():
            return cand
    raise RuntimeError(f"no free run folder under {root}")


def write_csv(path: Path, result, columns_extra: bool = True) -> None:
    """Quoted header, time first, one row per communication point (FMI cross-check style)."""
    n = result.n
    names = ["time", *[f"y{i + 1}" for i in range(n)], *[f"v{i + 1}" for i in range(n)], "F_ref", "u", "sigma", "e"]
    data = np.column_stack([result.t, result.x, result.F_ref, result.u, result.sigma, result.error])
    with open(path, "w") as f:
        f.write(",".join(f'"{c}"' for c in names) + "\n")
        np.savetxt(f, data, delimiter=",", fmt="%.17g")


class RunWriter:
    """Stage files for one run folder and publish them together."""

    def __init__(self, out_dir: str | Path):
        self.out = Path(out_dir)
        self.out.mkdir(parents=True, exist_ok=True)
        self.stage = Path(self.out / f".partial-{os.getpid()}")
        shutil.rmtree(self.stage, ignore_errors=True)
        self.stage.mkdir()

    def path(self, name: str) -> Path:
        return self.stage / name

    def write_text(self, name: str, text: str) -> Path:
        p = self.path(name)
        p.write_text(text)
        return p

    def write_json(self, name: str, obj) -> Path:
        return self.write_text(name, json.dumps(obj, indent=2, sort_keys=True) + "\n")

    def publish(self) -> list[Path]:
        """Move every staged file into the run folder, ``metrics.json`` last."""
        names = sorted(p.name for p in self.stage.iterdir())
        names.sort(key=lambda s: s == "metrics.json")
        out = []
        for name in names:
            os.replace(self.stage / name, self.out / name)
            out.append(self.out / name)
        self.stage.rmdir()
        return out

    def discard(self) -> None:
        shutil.rmtree(self.stage, ignore_errors=True)
