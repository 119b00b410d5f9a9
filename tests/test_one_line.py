"""Every bad input gets one line (or a problem in a report), never a traceback nor "internal error" (issue 21).

One table per class of input, each member a way to get it wrong that broke before: malformed
FMU content for ``cosim validate``, usage errors it blamed on the FMU, an FMU that leaves a
process holding the check's output, a damaged ``sweep.json``, a ``cosim build --out`` that
cannot be written, and files a user names that are not regular files, too large, or quoted
whole in a message.
"""
from __future__ import annotations

import json
import os
import re
import struct
import subprocess
import sys
from pathlib import Path

import pytest

from cosim.cli import main
from cosim.compliance import validate
from test_validate import _build_first_order, _copy, _failed, _write_cross_check

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "scenarios" / "paper.toml"
SO = "binaries/linux64/FirstOrder.so"
MIB = 2**20


@pytest.fixture(scope="module")
def first_order(tmp_path_factory) -> Path:
    """The third-party C FMU (tests/third_party), with its cross-check files beside it."""
    folder = tmp_path_factory.mktemp("one_line")
    fmu = _build_first_order(folder)
    _write_cross_check(folder)
    return fmu


def _one_line(err: str, *says: str) -> None:
    assert err.count("\n") == 1, err[:2000]
    assert "Traceback" not in err and "internal error" not in err, err[:2000]
    assert len(err) < 1200, f"a line of {len(err)} characters"
    for s in says:
        assert s in err, err


# -- cosim validate: malformed FMU content is a problem naming the attribute -----------------
def _xml(pattern: str, replacement: str):
    return dict(xml=lambda t: re.sub(pattern, replacement, t, count=1))


def _elf(patch):
    return {SO.replace("/", "__").replace(".", "_dot_"): patch}


def _sections(b: bytes) -> list[tuple[int, int, int]]:
    """(header offset, type, link) of every section of the 64-bit little-endian ELF ``b``."""
    shoff, = struct.unpack_from("<Q", b, 0x28)
    size, count = struct.unpack_from("<HH", b, 0x3A)
    out = []
    for i in range(count):
        at = shoff + i * size
        out.append((at, struct.unpack_from("<I", b, at + 4)[0], struct.unpack_from("<I", b, at + 0x28)[0]))
    return out


def _put(b: bytes, at: int, value: int) -> bytes:
    b = bytearray(b)
    struct.pack_into("<Q", b, at, value)
    return bytes(b)


def _moved(section: str, value: int):
    """An edit that sets the file offset of ``.dynsym`` (or of its string table, ``.dynstr``) to ``value``."""
    def patch(b: bytes) -> bytes:
        sections = _sections(b)
        at, _, link = next(s for s in sections if s[1] == 11)  # SHT_DYNSYM
        return _put(b, (at if section == ".dynsym" else sections[link][0]) + 0x18, value)
    return patch


MALFORMED = {
    # name: (edits of the FMU, dynamic checks run, (check, text of its problem) or None: no problem)
    "maxOutputDerivativeOrder not a number": (
        _xml(r"<CoSimulation", '<CoSimulation maxOutputDerivativeOrder="abc"'), [],
        ("xml.co-simulation", 'maxOutputDerivativeOrder = "abc" is not an unsigned 32-bit integer')),
    "maxOutputDerivativeOrder not an integer": (
        _xml(r"<CoSimulation", '<CoSimulation maxOutputDerivativeOrder="1.5"'), [],
        ("xml.co-simulation", 'maxOutputDerivativeOrder = "1.5"')),
    "maxOutputDerivativeOrder of 5000 digits": (
        _xml(r"<CoSimulation", f'<CoSimulation maxOutputDerivativeOrder="{"9" * 5000}"'), [],
        ("xml.co-simulation", "(5,000 characters)")),
    "stopTime not a number": (
        _xml(r'stopTime="5"', 'stopTime="soon"'), [],
        ("xml.default-experiment", 'DefaultExperiment stopTime = "soon" is not a number')),
    "valueReference not a number": (
        _xml(r'name="u" valueReference="0"', 'name="u" valueReference="u0"'), [],
        ("xml.value-references", 'ScalarVariable valueReference = "u0"')),
    "stopTime = 1e308": (_xml(r'stopTime="5"', 'stopTime="1e308"'), ["run.default-experiment"], None),
    "stepSize = 1e-320": (_xml(r'stepSize="0.01"', 'stepSize="1e-320"'), ["run.default-experiment"], None),
    "startTime = -1e308, stopTime = 1e308": (
        _xml(r'startTime="0" stopTime="5"', 'startTime="-1e308" stopTime="1e308"'), ["run.default-experiment"], None),
    "ELF e_shoff = 2^63": (_elf(lambda b: _put(b, 0x28, 2**63)), [], None),
    "ELF e_shoff = 2^64 - 1": (_elf(lambda b: _put(b, 0x28, 2**64 - 1)), [], None),
    "ELF .dynsym at 2^63": (_elf(_moved(".dynsym", 2**63)), [], None),
    "ELF .dynstr at 2^63": (_elf(_moved(".dynstr", 2**63)), [], None),
    "zip64 locator spanning 2 disks": (dict(raw=lambda b: _zip64_locator(b, disk=1, disks=2)), [],
                                       ("fmu.archive", "the zip archive is corrupt (zipfiles that span multiple")),
    "zip64 locator, disk 7": (dict(raw=lambda b: _zip64_locator(b, disk=7, disks=1)), [],
                              ("fmu.archive", "the zip archive is corrupt")),
    "zip: the end record's directory offset 2^31 - 1": (  # zipfile seeks before the file's start: EINVAL
        dict(raw=lambda b: _directory_at(b, 2**31 - 1)), [], ("fmu.archive", "zip entry modelDescription.xml")),
}


def _directory_at(b: bytes, offset: int) -> bytes:
    """``b`` with its end record's offset of the central directory set to ``offset``."""
    b = bytearray(b)
    struct.pack_into("<L", b, b.rfind(b"PK\x05\x06") + 16, offset)
    return bytes(b)


def _zip64_locator(b: bytes, disk: int, disks: int) -> bytes:
    """``b`` with a zip64 end-of-central-directory locator before its end record."""
    at = b.rfind(b"PK\x05\x06")
    return b[:at] + struct.pack("<4sLQL", b"PK\x06\x07", disk, 0, disks) + b[at:]


@pytest.mark.parametrize("name", list(MALFORMED))
def test_malformed_fmu_content_is_a_problem_in_the_report(first_order, tmp_path, name):
    edits, only, expected = MALFORMED[name]
    raw = edits.get("raw")
    fmu = _copy(first_order, tmp_path / "FirstOrder.fmu", **{k: f for k, f in edits.items() if k != "raw"})
    if raw is not None:
        fmu.write_bytes(raw(fmu.read_bytes()))
    report = validate(fmu, only=only, max_steps=1000)  # raised before: ValueError, OverflowError
    messages = [p.line() for p in report.problems]
    assert not [m for m in messages if "raised" in m], messages
    assert all(len(m) < 1000 for m in messages), "a value quoted whole"
    if expected is None:
        assert not [m for m in messages if m.startswith(tuple(only))], messages
    else:
        check, text = expected
        assert any(text in p.message for p in _failed(report).get(check, [])), messages
        assert len(report.results) == (1 if check == "fmu.archive" else 8), "the static checks all ran"


# -- cosim validate: a file the user named that cannot serve is bad usage (exit 2) -------------
def _files(tmp_path: Path, first_order: Path, **contents) -> dict:
    """Each of ``contents`` (name: bytes) written into ``tmp_path``; the FMU copied there without
    its cross-check files."""
    fmu = tmp_path / "Model.fmu"
    fmu.write_bytes(first_order.read_bytes())
    paths = {"fmu": fmu}
    for name, data in contents.items():
        paths[name] = tmp_path / f"{name}.csv"
        paths[name].write_bytes(data)
    return paths


GOOD_INPUT = b'"time","u"\n0.0,1.0\n5.0,1.0\n'
USAGE = {
    # name: (files, cosim validate options, what the line says)
    "--reference not UTF-8": (dict(ref=b'"time","y"\n0.0,\xff\n'), ["--reference", "ref"],
                              "--reference {ref}: not UTF-8 text (byte 0xff at offset 15)"),
    "--reference not a CSV": (dict(ref=b"garbage\n"), ["--reference", "ref"],
                              "--reference {ref}: not an FMI cross-check CSV"),
    "--reference a header only": (dict(ref=b'"time","y"\n'), ["--reference", "ref"],
                                  "--reference {ref}: not an FMI cross-check CSV"),
    "--input not UTF-8": (dict(ref=b'"time","y"\n0.0,0.0\n', inp=b'"time","u"\n\xfe,1\n'),
                          ["--reference", "ref", "--input", "inp"], "--input {inp}: not UTF-8 text"),
    "--input garbage, no reference": (dict(inp=b"\x00garbage"), ["--input", "inp"],
                                      "--input {inp}: there is no reference to compare the run with"),
    "--input, no reference": (dict(inp=GOOD_INPUT), ["--input", "inp"],
                              "--input {inp}: there is no reference to compare the run with"),
    "--reference a FIFO": (dict(), ["--reference", "fifo"], "--reference {fifo}: cannot be read (a FIFO"),
    "--input /dev/zero": (dict(ref=b'"time","y"\n0.0,0.0\n'), ["--reference", "ref", "--input", "/dev/zero"],
                          "--input /dev/zero: cannot be read (a character device, not a regular file)"),
}


@pytest.mark.parametrize("name", list(USAGE))
def test_a_cross_check_file_that_cannot_serve_is_bad_usage(first_order, tmp_path, capsys, name):
    files, options, says = USAGE[name]
    paths = _files(tmp_path, first_order, **files)
    os.mkfifo(paths.setdefault("fifo", tmp_path / "fifo.csv"))
    argv = [str(paths.get(o, o)) for o in options]
    assert main(["validate", str(paths["fmu"]), *argv, "--timeout", "20"]) == 2
    captured = capsys.readouterr()
    _one_line(captured.err, "cosim validate: error: " + says.format(**{k: v for k, v in paths.items()}))
    assert captured.out == ""


# -- cosim validate: an FMU whose child process keeps the output open ------------------------
@pytest.fixture(scope="module")
def forking(tmp_path_factory) -> Path:
    """FirstOrder whose fmi2Instantiate forks a child that sleeps 30 s with stdout and stderr open."""
    return _build_first_order(tmp_path_factory.mktemp("forking"), "DEFECT_FORK")


@pytest.mark.parametrize("check", ["run.default-experiment", "reset.same-run", "sequence.do-step-before-initialization"])
def test_a_process_the_fmu_leaves_running_is_reported_as_such(forking, check):
    report = validate(forking, only=[check], timeout=10)  # before: a hang "during fmi2FreeInstance"
    (p,) = _failed(report)[check]
    assert p.location.startswith("after fmi2FreeInstance(")
    assert "a child process the FMU started was still running and kept the check's output open" in p.message
    assert report.results[-1].seconds < 8


# -- a damaged sweep.json ----------------------------------------------------------------------
def _manifest(**fields) -> str:
    from fmu_kit.build import package_version

    return json.dumps({"format": 1, "fingerprint": "0" * 64, "project_version": package_version(),
                       "spec": {"name": "old"}, **fields})


MANIFESTS = {
    "spec a string": (_manifest(spec="str"), "field 'spec' must be an object, got 'str'"),
    "spec a list": (_manifest(spec=[1, 2]), "field 'spec' must be an object, got [1, 2]"),
    "spec a number": (_manifest(spec=5), "field 'spec' must be an object, got 5"),
    "spec null": (_manifest(spec=None), "field 'spec' must be an object, got None"),
    "nested too deeply": ("[" * 100_000 + "]" * 100_000, "not JSON"),
}


@pytest.mark.parametrize("name", list(MANIFESTS))
def test_a_damaged_manifest_is_one_line(tmp_path, capsys, name):
    text, says = MANIFESTS[name]
    spec = tmp_path / "spec.toml"
    spec.write_text(f'[sweep]\nname = "t"\nbase = "{PAPER}"\n[set]\n"simulation.backend" = "inprocess"\n'
                    '[[grid]]\nkey = "plant.m_c"\nvalues = [0.09, 0.1]\n')
    out = tmp_path / "out"
    out.mkdir()
    (out / "sweep.json").write_text(text)
    assert main(["sweep", str(spec), "--out", str(out), "--no-progress"]) == 2
    _one_line(capsys.readouterr().err, f"--out {out}: sweep.json cannot be read (", says)


# -- cosim build --out: checked before anything is built ---------------------------------------
BUILD_OUT = {
    "a file": (lambda tmp: tmp / "sp.toml", "is a file, not a folder"),
    "under a file": (lambda tmp: tmp / "sp.toml" / "x", "is a file, not a folder"),
    "in /proc": (lambda tmp: Path("/proc/x"), "nothing can be made in /proc"),
    "/proc itself": (lambda tmp: Path("/proc"), "/proc"),  # as root: nothing can be made in /proc
    "a file, --controller": (lambda tmp: tmp / "sp.toml", "is a file, not a folder"),
}


@pytest.mark.parametrize("name", list(BUILD_OUT))
def test_build_out_is_checked_first(tmp_path, capsys, name):
    where, says = BUILD_OUT[name]
    (tmp_path / "sp.toml").write_text("")
    out = where(tmp_path)
    extra = ["--controller"] if "--controller" in name else []
    assert main(["build", "--out", str(out), *extra]) == 2
    _one_line(capsys.readouterr().err, f"cosim build: error: --out {out}: ", says)


SWEEP_OUT = {  # name: (the --out, what the line says); each exited 1 with a raw [Errno N] line
    "in /proc": (lambda tmp: Path("/proc/x"), "nothing can be made in /proc"),
    "under a file": (lambda tmp: tmp / "sp.toml" / "x", "is a file, not a folder"),
    "a broken link": (lambda tmp: tmp / "link", "is a broken symbolic link"),
    "a name too long": (lambda tmp: tmp / ("n" * 300), "File name too long"),
}


@pytest.mark.parametrize("name", list(SWEEP_OUT))
def test_sweep_out_is_checked_first(tmp_path, capsys, name):
    where, says = SWEEP_OUT[name]
    (tmp_path / "sp.toml").write_text("")
    (tmp_path / "link").symlink_to(tmp_path / "missing" / "sw")
    out = where(tmp_path)
    assert main(["sweep", str(ROOT / "scenarios" / "sweep-smoke.toml"), "--out", str(out), "--no-progress"]) == 2
    _one_line(capsys.readouterr().err, f"cosim sweep: error: --out {out}: ", says)
    assert not (tmp_path / "missing").exists()


# -- files a user names: regular, bounded, quoted short ----------------------------------------
def _fifo(tmp: Path, name: str) -> Path:
    path = tmp / name
    os.mkfifo(path)
    return path


def _big(tmp: Path, name: str, text: str) -> Path:
    path = tmp / name
    path.write_text(text)
    return path


def _spec_with_force(tmp: Path, force: Path) -> Path:
    return _big(tmp, "sc.toml", f'[[disturbance]]\nkind = "csv"\nmass = 1\nfile = "{force}"\n')


FILES = {
    # name: (arguments of cosim given the tmp folder, what the line says)
    "scenario /dev/zero": (lambda t: ["run", "/dev/zero"], "scenario file /dev/zero: cannot be read (a character "
                                                           "device, not a regular file)"),
    "scenario a FIFO": (lambda t: ["run", _fifo(t, "s.toml")], "cannot be read (a FIFO (named pipe), not a regular"),
    "scenario of 17 MiB": (lambda t: ["run", "--backend", "inprocess", "--stop", "0.01", "--no-figures",
                                      _big(t, "s.toml", "# " + "x" * (17 * MIB) + "\n")],
                           "cannot be read (larger than the 16 MiB"),
    "sweep spec a FIFO": (lambda t: ["sweep", _fifo(t, "sp.toml"), "--out", t / "o"], "sweep spec "),
    "sweep spec /dev/zero": (lambda t: ["sweep", "/dev/zero", "--out", t / "o"], "not a regular file"),
    "force CSV of 17 MiB": (lambda t: ["run", "--backend", "inprocess", "--stop", "0.01", "--no-figures",
                                       _spec_with_force(t, _big(t, "f.csv", "time,force\n" + "0,0\n" * (5 * MIB)))],
                            "disturbance[0].file: cannot read"),
    "a key of 10 MB": (lambda t: ["run", _big(t, "s.toml", "[plant]\n" + "k" * 10**7 + " = 1\n")],
                       "unknown key; allowed: n, m_c, k, g, c"),
    "a value of 10 MB": (lambda t: ["run", _big(t, "s.toml", '[plant]\nk = "' + "k" * 10**7 + '"\n')],
                         "plant.k must be finite and > 0, got 'kkk"),
    "a section of 10 MB": (lambda t: ["run", _big(t, "s.toml", "[" + "s" * 10**7 + "]\n")],
                           "unknown section; allowed: plant"),
}


def _limited():
    import resource

    resource.setrlimit(resource.RLIMIT_AS, (2 * 2**30, 2 * 2**30))  # a read without bound fails, not the machine


@pytest.mark.parametrize("name", list(FILES))
def test_a_file_the_user_names_is_read_only_if_regular_and_bounded(tmp_path, name):
    argv, says = FILES[name]
    args = [str(a) for a in argv(tmp_path)]
    r = subprocess.run([sys.executable, "-m", "cosim.cli", *args, "--out" if args[0] == "run" else "--no-progress",
                        *([str(tmp_path / "run")] if args[0] == "run" else [])], capture_output=True, text=True,
                       timeout=30, cwd=tmp_path, preexec_fn=_limited, stdin=subprocess.DEVNULL)
    assert r.returncode == 2, r.stderr[-2000:]
    _one_line(r.stderr, says)
    assert not (tmp_path / "run").exists()
