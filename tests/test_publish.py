"""Run folders: a non-empty --out is refused unless --force, a run is published whole, and an
unwritable --out (or `cosim validate --report`) is found before anything runs."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

COSIM = [sys.executable, "-m", "cosim.cli"]
QUICK = ["--backend", "inprocess", "--stop", "0.3"]


def cosim(*args, cwd, prefix=()):
    return subprocess.run([*prefix, *COSIM, *map(str, args)], capture_output=True, text=True, cwd=cwd, timeout=300)


def one_error(r, *words):
    """``r`` failed with exit 2 and one line holding every word, before anything ran."""
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    for w in words:
        assert str(w) in lines[0], lines[0]
    assert r.stdout == ""  # no run summary, no check lines: nothing ran
    return lines[0]


def tree(folder: Path) -> dict:
    return {str(p.relative_to(folder)): p.read_bytes() if p.is_file() else None for p in sorted(folder.rglob("*"))}


@pytest.fixture
def readonly(tmp_path):
    """A read-only folder ``ro`` and the command prefix under which it is read-only.

    Not root: a chmod 555 folder. Root ignores permissions, so there it is a read-only tmpfs
    mounted over ``ro`` in a private mount namespace (``unshare -m``) of the command only.
    """
    ro = tmp_path / "ro"
    ro.mkdir()
    if os.geteuid() != 0:
        ro.chmod(0o555)
        yield ro, ()
        ro.chmod(0o755)
        return
    script = 'mount -t tmpfs -o ro none "$0" && exec "$@"'
    probe = subprocess.run(["unshare", "-m", "sh", "-c", script, str(ro), "true"], capture_output=True) \
        if shutil.which("unshare") else None
    if probe is None or probe.returncode != 0:
        pytest.skip("root, and no `unshare -m` to mount a read-only folder")
    yield ro, ("unshare", "-m", "sh", "-c", script, str(ro))


# -- a folder that is not empty -------------------------------------------------------------
def test_a_non_empty_out_is_refused_without_force(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "results.csv").write_text("an earlier run\n")
    before = tree(out)
    r = cosim("run", *QUICK, "--out", out, cwd=tmp_path)
    one_error(r, f"--out {out}", "not empty", "--force")
    assert tree(out) == before
    # an empty folder is taken as it is
    empty = tmp_path / "empty"
    empty.mkdir()
    r = cosim("run", *QUICK, "--no-figures", "--out", empty, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == str(empty)
    assert {p.name for p in empty.iterdir()} == {"results.csv", "results_open_loop.csv", "scenario.toml",
                                                 "metrics.json"}


def test_force_replaces_an_earlier_run_and_leaves_nothing_of_it(tmp_path):
    out = tmp_path / "out"
    r = cosim("run", *QUICK, "--out", out, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert (out / "fig5b_sigma.png").is_file() and (out / "results_open_loop.csv").is_file()
    (out / ".partial-99999").mkdir()  # what an older version's killed run left inside its folder
    r = cosim("run", *QUICK, "--set", "controller.W=3000", "--no-figures", "--no-companion", "--force", "--out", out,
              cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in out.iterdir()) == ["metrics.json", "results.csv", "scenario.toml"]
    assert "W = 3000.0" in (out / "scenario.toml").read_text()
    assert "open_loop_companion" not in json.loads((out / "metrics.json").read_text())
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # no staging or old folder beside it


@pytest.mark.parametrize("other", ["notes.txt", "results", "fig2_open_loop.png/"])
def test_force_refuses_a_folder_that_holds_more_than_a_run(tmp_path, other):
    out = tmp_path / "out"
    out.mkdir()
    (out / "metrics.json").write_text("{}\n")
    if other.endswith("/"):
        (out / other).mkdir()  # a folder where a run writes a file
    else:
        (out / other).write_text("mine\n")
    before = tree(out)
    r = cosim("run", *QUICK, "--force", "--out", out, cwd=tmp_path)
    one_error(r, f"--out {out}", "--force clears only what a run writes", f"holds {other.rstrip('/')}")
    assert tree(out) == before


def test_the_default_out_is_a_new_folder_each_time(tmp_path):
    for _ in range(2):
        r = cosim("run", *QUICK, "--no-figures", "--no-companion", cwd=tmp_path)
        assert r.returncode == 0, r.stderr
    runs = sorted((tmp_path / "runs").iterdir())
    assert len(runs) == 2 and all((p / "metrics.json").is_file() for p in runs)
    (tmp_path / "runs2").write_text("a file")
    r = cosim("run", *QUICK, "--out", tmp_path / "runs2" / "x", cwd=tmp_path)
    one_error(r, "runs2 is a file, not a folder")


@pytest.mark.skipif(os.geteuid() != 0 or not shutil.which("unshare"), reason="needs root to mount a folder")
def test_a_mount_point_out_is_filled_in_place(tmp_path):
    # a mount point cannot be renamed: the run is staged inside it and moved in, metrics.json last
    out = tmp_path / "mnt"
    out.mkdir()
    run = f"{sys.executable} -m cosim.cli run {' '.join(QUICK)} --out {out}"
    script = (f'mount -t tmpfs none {out} && {run} && {run} --no-figures --no-companion --force '
              f'&& ls -A {out} && {run}; echo "status $?"')
    r = subprocess.run(["unshare", "-m", "sh", "-c", script], capture_output=True, text=True, cwd=tmp_path,
                       timeout=300)
    if "mount:" in r.stderr:
        pytest.skip(f"cannot mount here: {r.stderr.strip()}")
    listed = r.stdout.split(f"{out}\n")[2].split()
    assert listed[:3] == ["metrics.json", "results.csv", "scenario.toml"], r.stdout
    assert listed[-2:] == ["status", "2"] and "not empty" in r.stderr


def test_out_dot_fills_the_current_folder_in_place(tmp_path):
    # renaming the current folder away would leave the user's shell in a deleted folder
    here = tmp_path / "here"
    here.mkdir()
    inode = here.stat().st_ino
    for force in ([], ["--force"]):
        r = cosim("run", *QUICK, "--no-figures", *force, "--out", ".", cwd=here)
        assert r.returncode == 0, r.stderr
    assert here.stat().st_ino == inode
    assert sorted(p.name for p in here.iterdir()) == ["metrics.json", "results.csv", "results_open_loop.csv",
                                                      "scenario.toml"]


# -- an --out that cannot be written ----------------------------------------------------------
def test_an_unwritable_out_is_refused_before_the_run(tmp_path, readonly):
    ro, prefix = readonly
    afile = tmp_path / "afile"
    afile.write_text("x")
    for out, words in [(afile, ["afile is a file, not a folder"]),
                       (afile / "below", ["afile is a file, not a folder"]),
                       (ro, [str(ro), "not writable" if not prefix else "read-only file system"]),
                       (ro / "sub" / "run", [str(ro), "not writable" if not prefix else "read-only file system"])]:
        r = cosim("run", *QUICK, "--out", out, cwd=tmp_path, prefix=prefix)
        one_error(r, f"--out {out}:", *words)
    assert afile.read_text() == "x" and not list(ro.iterdir())


def test_an_unwritable_validate_report_is_refused_before_the_checks(tmp_path, readonly):
    from cosim.fmu_cache import ensure_fmu

    fmu = ensure_fmu(3)
    ro, prefix = readonly
    afile = tmp_path / "afile"
    afile.write_text("x")
    folder = tmp_path / "folder"
    folder.mkdir()
    for report, words in [(folder, ["is a folder, not a file"]),
                          (tmp_path / "missing" / "r.json", ["the folder", "missing does not exist"]),
                          (afile / "r.json", ["afile is a file, not a folder"]),
                          (ro / "r.json", [str(ro), "not writable" if not prefix else "read-only file system"])]:
        r = cosim("validate", fmu, "--report", report, cwd=tmp_path, prefix=prefix)
        one_error(r, f"--report {report}:", *words)
    assert afile.read_text() == "x" and not list(folder.iterdir())
