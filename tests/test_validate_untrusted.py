"""`cosim validate` on hostile FMUs: no binary from outside the FMU is loaded, the archive is bounded,
and a damaged archive is a problem report, never an internal error.

Each hostile FMU is the real one (the ``fmu3`` fixture) with its zip rewritten. A library whose
constructor leaves a marker file shows whether anything loaded it.
"""
import io
import json
import os
import shutil
import stat
import struct
import subprocess
import sys
import tempfile
import zipfile
import zlib
from pathlib import Path

import pytest

from cosim.cli import main
from cosim.compliance import validate
from cosim.compliance.dynamic import CHECKS
from cosim.compliance.model import read_model_info
from cosim.compliance.static import check_binary, check_capabilities
from cosim.compliance.suite import _run_child
from test_validate import _copy, _failed, _md, _sub

BINARY = "binaries/linux64/CableFmu.so"
MIB = 2**20

MARKER_C = r"""
#include <stdio.h>
#include <stdlib.h>
/* runs when the library is loaded, before any FMI call: leaves the file $COSIM_TEST_MARKER */
__attribute__((constructor)) static void loaded(void) {
    const char *marker = getenv("COSIM_TEST_MARKER");
    FILE *f = marker ? fopen(marker, "w") : NULL;
    if (f) { fputs("loaded\n", f); fclose(f); }
}
"""


@pytest.fixture(scope="module")
def evil_so(tmp_path_factory) -> Path:
    """A shared library that leaves a marker file when it is loaded."""
    from fmpy import platform

    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None or platform != "linux64":
        pytest.skip("needs a C compiler on linux64")
    folder = tmp_path_factory.mktemp("evil")
    (folder / "evil.c").write_text(MARKER_C)
    run = subprocess.run([cc, "-shared", "-fPIC", "-o", str(folder / "evil.so"), str(folder / "evil.c")],
                         capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    return folder / "evil.so"


@pytest.fixture
def marker(tmp_path, monkeypatch) -> Path:
    """The file the library leaves when something loads it (in this process or a child)."""
    path = tmp_path / "loaded.marker"
    monkeypatch.setenv("COSIM_TEST_MARKER", str(path))
    return path


def _with_identifier(fmu3, dest: Path, xml_value: str) -> Path:
    """A copy whose modelIdentifier is ``xml_value`` (as written in the XML)."""
    replacement = 'modelIdentifier="{}"'.format(xml_value.replace("\\", "\\\\"))  # re.sub's escapes
    return _copy(fmu3, dest, xml=lambda t: _sub('modelIdentifier="CableFmu"', replacement, t))


def _append(fmu: Path, name: str, data: bytes, symlink: bool = False,
            compress_type: int = zipfile.ZIP_DEFLATED) -> None:
    """Add the entry ``name`` to ``fmu``; as a symbolic link to ``data`` if ``symlink``."""
    info = zipfile.ZipInfo(name)
    info.compress_type = compress_type
    if symlink:
        info.create_system, info.external_attr = 3, (stat.S_IFLNK | 0o777) << 16
    with zipfile.ZipFile(fmu, "a") as z:
        z.writestr(info, data)


def _headers(data: bytes, name: str) -> tuple[int, int]:
    """Offsets of ``name``'s local header and its central directory record in the zip ``data``."""
    with zipfile.ZipFile(io.BytesIO(data)) as z:
        local, pos = z.getinfo(name).header_offset, z.start_dir
    while True:
        n, m, k = struct.unpack_from("<HHH", data, pos + 28)
        if data[pos + 46:pos + 46 + n] == name.encode():
            return local, pos
        pos += 46 + n + m + k


def _patch(fmu: Path, name: str, **fields) -> None:
    """Overwrite ``name``'s header fields (``method``, ``crc``, ``size`` unpacked) in both its headers."""
    at = {"method": (8, 10, "<H"), "crc": (14, 16, "<I"), "size": (22, 24, "<I")}  # local, central offsets
    data = bytearray(fmu.read_bytes())
    local, central = _headers(bytes(data), name)
    for field, value in fields.items():
        in_local, in_central, fmt = at[field]
        struct.pack_into(fmt, data, local + in_local, value)
        struct.pack_into(fmt, data, central + in_central, value)
    fmu.write_bytes(bytes(data))


def _flip(fmu: Path, name: str, at: int) -> None:
    """Flip the byte ``at`` of ``name``'s data as stored in the zip."""
    data = bytearray(fmu.read_bytes())
    local, _ = _headers(bytes(data), name)
    n, m = struct.unpack_from("<HH", data, local + 26)
    data[local + 30 + n + m + at] ^= 0xFF
    fmu.write_bytes(bytes(data))


def _append_zeros(fmu: Path, name: str, mib: int, declared: int | None = None) -> None:
    """Add ``name``: ``mib`` MiB of zeros, deflated, in about a kilobyte per MiB and never the whole
    of it in memory (one compressed MiB repeated: a full flush makes each block independent).
    ``declared`` is the unpacked size its headers claim (default: the true one)."""
    zeros = bytes(MIB)
    c = zlib.compressobj(9, zlib.DEFLATED, -15)
    block = c.compress(zeros) + c.flush(zlib.Z_FULL_FLUSH)
    crc = 0
    for _ in range(mib):
        crc = zlib.crc32(zeros, crc)
    _append(fmu, name, block * mib + c.flush(), compress_type=zipfile.ZIP_STORED)  # the stream, as it is
    _patch(fmu, name, method=zipfile.ZIP_DEFLATED, crc=crc, size=mib * MIB if declared is None else declared)


def _with_big_xml(fmu3, dest: Path, mib: int) -> Path:
    """A copy whose modelDescription.xml carries ``mib`` MiB of XML comments (well-formed), streamed in."""
    declaration, root, rest = _md(fmu3).split("\n", 2)
    comments = ("<!-- " + "x" * 1014 + " -->\n").encode() * 1024  # 1 MiB of them
    _copy(fmu3, dest, modelDescription_dot_xml=None)
    with zipfile.ZipFile(dest, "a", zipfile.ZIP_DEFLATED) as z, z.open("modelDescription.xml", "w") as f:
        f.write(f"{declaration}\n{root}\n".encode())
        for _ in range(mib):
            f.write(comments)
        f.write(rest.encode())
    return dest


def _archive_problems(report) -> list[str]:
    return [p.message for p in _failed(report).get("fmu.archive", [])]


# -- the marker works --------------------------------------------------------------------------
def test_the_marker_library_leaves_its_marker_when_loaded(evil_so, marker):
    run = subprocess.run([sys.executable, "-c", f"import ctypes; ctypes.CDLL({str(evil_so)!r})"])
    assert run.returncode == 0 and marker.read_text() == "loaded\n"  # so its absence below means something


# -- modelIdentifier -----------------------------------------------------------------------------
@pytest.mark.parametrize("ups", [4, 40])
def test_a_model_identifier_that_leads_outside_loads_nothing(fmu3, evil_so, marker, tmp_path, monkeypatch, capsys,
                                                             ups):
    # the FMU is extracted into t/cosim_validate_*/fmu, so from binaries/linux64, 4 x ".." is t
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "t"))
    (tmp_path / "t" / "x").mkdir(parents=True)
    shutil.copy(evil_so, tmp_path / "t" / "x" / "evil.so")
    target = "x/evil" if ups == 4 else str(tmp_path / "t" / "x" / "evil").lstrip("/")
    identifier = "../" * ups + target
    fmu = _with_identifier(fmu3, tmp_path / "CableFmu.fmu", identifier)
    assert main(["validate", str(fmu)]) == 1
    out = capsys.readouterr().out
    assert not marker.exists(), "the library outside the FMU was loaded"
    assert f"CoSimulation modelIdentifier = {identifier!r} is not a plain identifier" in out
    assert out.count("modelIdentifier = ") == 1
    skipped = [line.split()[1] for line in out.splitlines() if line.startswith("skip")]
    assert skipped == ["binary.exports", *CHECKS], out
    assert "does not export" not in out and "internal error" not in out


@pytest.mark.parametrize("xml_value, value", [
    ("a/b", "a/b"), ("..", ".."), ("1abc", "1abc"), ("a-b", "a-b"), ("", ""), ("a\\b", "a\\b"),
    ("abc&#10;", "abc\n"),  # a trailing newline, which a regex ending in $ would let through
    ("évil", "évil"), ("Cable Fmu", "Cable Fmu"),
])
def test_a_model_identifier_that_is_not_plain_is_one_static_problem(fmu3, evil_so, marker, tmp_path,
                                                                    xml_value, value):
    fmu = _with_identifier(fmu3, tmp_path / "CableFmu.fmu", xml_value)
    # the library the identifier names, inside the FMU: loading it would leave the marker
    _append(fmu, f"binaries/linux64/{value}.so", evil_so.read_bytes())
    report = validate(fmu)
    assert not marker.exists(), f"binaries/linux64/{value!r}.so was loaded"
    about = [p for p in report.problems if "modelIdentifier" in p.message]
    assert len(about) == 1 and about[0].check == "xml.co-simulation", report.problems
    assert f"modelIdentifier = {value!r} is not a plain identifier" in about[0].message
    assert about[0].location.startswith("modelDescription.xml line ")
    for r in report.results:
        if r.name == "binary.exports" or r.name in CHECKS:
            assert r.status == "skipped" and "not a plain identifier" in r.note, (r.name, r.note)


def test_a_nul_in_the_model_identifier_is_refused_before_any_path_is_made(fmu3, tmp_path):
    info = read_model_info(_md(fmu3).encode())
    info.model_identifier = "Cable\x00Fmu"  # XML cannot carry a NUL, so the check is shown on the parsed model
    (p,) = check_capabilities(info).problems
    assert "modelIdentifier = 'Cable\\x00Fmu' is not a plain identifier" in p.message
    r = check_binary(tmp_path, info)  # today: ValueError (embedded null byte) from the path
    assert r.status == "skipped" and "not a plain identifier" in r.note
    # and as XML, &#0; is not well-formed: one clean problem
    fmu = _with_identifier(fmu3, tmp_path / "CableFmu.fmu", "Cable&#0;Fmu")
    (p,) = _failed(validate(fmu))["xml.fmpy"]
    assert "not well-formed" in p.message


# -- symbolic links --------------------------------------------------------------------------------
@pytest.mark.parametrize("entry, link", [
    (BINARY, "{evil}"),                                       # the binary, to the library outside
    (BINARY, "../../../../../../../../../../../..{evil}"),    # the same, relative
    ("binaries/linux64", "{folder}"),                         # the binaries' folder, to a folder outside
])
def test_a_symlink_entry_is_not_extracted(fmu3, evil_so, marker, tmp_path, entry, link):
    outside = tmp_path / "outside"
    outside.mkdir()
    shutil.copy(evil_so, outside / "CableFmu.so")
    drop = {"binaries__linux64__" + name.replace(".", "_dot_"): None
            for name in ("CableFmu.so", "libpythonfmu-export.so")} if entry == "binaries/linux64" else \
        {"binaries__linux64__CableFmu_dot_so": None}
    fmu = _copy(fmu3, tmp_path / "CableFmu.fmu", **drop)
    _append(fmu, entry, link.format(evil=outside / "CableFmu.so", folder=outside).encode(), symlink=True)
    report = validate(fmu)
    assert not marker.exists()
    (p,) = _failed(report)["fmu.archive"]
    assert (p.location, p.message) == (entry, "is a symbolic link; not extracted (an FMU holds files only)")
    assert {r.status for r in report.results if r.name in CHECKS} == {"skipped"}


@pytest.mark.parametrize("linked", ["binary", "folder"])
def test_a_binary_that_resolves_outside_is_neither_read_nor_loaded(fmu3, evil_so, marker, tmp_path, linked):
    """The extracted FMU as the child processes see it, with a symbolic link on disk (which the
    extraction never makes, but the binary's path is checked again where it is loaded)."""
    work = tmp_path / "work"
    root = work / "fmu"
    outside = tmp_path / "outside" / "linux64"
    outside.mkdir(parents=True)
    shutil.copy(evil_so, outside / "CableFmu.so")
    if linked == "binary":
        (root / "binaries" / "linux64").mkdir(parents=True)
        (root / "binaries" / "linux64" / "CableFmu.so").symlink_to(outside / "CableFmu.so")
    else:
        root.mkdir(parents=True)
        (root / "binaries").symlink_to(outside.parent)
    (root / "resources").mkdir()
    info = read_model_info(_md(fmu3).encode())
    real = os.path.realpath(outside / "CableFmu.so")
    (p,) = check_binary(root, info).problems
    assert (p.location, p.message) == (BINARY, f"resolves to {real}, outside the FMU; not opened")
    (work / "config.json").write_text(json.dumps({"root": str(root), "info": info.to_dict(),
                                                  "options": {"max_steps": 10}}))
    r = _run_child("run.default-experiment", work, timeout=60)
    assert not marker.exists(), "the child loaded the library outside the FMU"
    (p,) = r.problems
    assert p.message == f"{BINARY} resolves to {real}, outside the FMU: not loaded"


def test_a_path_that_leaves_the_folder_is_still_refused(fmu3, tmp_path):
    fmu = _copy(fmu3, tmp_path / "CableFmu.fmu")
    for name in ("../escape.txt", "resources/../../escape.txt", "/tmp/escape.txt"):
        _append(fmu, name, b"x")
    problems = _failed(validate(fmu, only=[]))["fmu.archive"]
    assert [(p.location, p.message) for p in problems] == [
        (name, "the path leaves the FMU's folder; not extracted")
        for name in ("../escape.txt", "resources/../../escape.txt", "/tmp/escape.txt")]


# -- sizes --------------------------------------------------------------------------------------
def test_a_model_description_over_the_cap_is_not_read(fmu3, tmp_path, capsys):
    fmu = _with_big_xml(fmu3, tmp_path / "CableFmu.fmu", 20)  # well-formed, 20 MiB > 16 MiB
    assert main(["validate", str(fmu)]) == 1
    out = capsys.readouterr().out
    size = 20 * MIB + len(_md(fmu3).encode())
    assert (f"CableFmu.fmu: zip entry modelDescription.xml unpacks to {size:,} bytes, more than the "
            f"16,777,216 bytes allowed; not read") in out
    assert out.splitlines()[-1].startswith("1 checks: 0 passed, 1 failed")


def test_a_model_description_whose_header_lies_is_read_no_further(fmu3, tmp_path):
    fmu = _with_big_xml(fmu3, tmp_path / "CableFmu.fmu", 20)
    _patch(fmu, "modelDescription.xml", size=4096)  # 20 MiB of data, 4 KiB declared
    assert _archive_problems(validate(fmu, only=[])) == [
        "zip entry modelDescription.xml is corrupt (bad CRC-32)"]  # read up to the declared size, no further


def test_a_large_model_description_costs_no_memory(fmu3, tmp_path):
    """Peak memory of the static checks, each in a fresh process: the real FMU, then one whose
    modelDescription.xml is 100 MiB (today: read whole and parsed, 100s of MiB more)."""
    code = ("import resource, sys; from cosim.compliance import validate; "
            "r = validate(sys.argv[1], only=[]); "
            "print(r.compliant, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)")

    def peak(fmu) -> tuple[str, int]:
        run = subprocess.run([sys.executable, "-c", code, str(fmu)], capture_output=True, text=True)
        assert run.returncode == 0, run.stderr
        compliant, kib = run.stdout.split()
        return compliant, int(kib) * 1024

    big = _with_big_xml(fmu3, tmp_path / "CableFmu.fmu", 100)
    (base_ok, base), (big_ok, big_rss) = peak(fmu3), peak(big)
    assert big_rss < base + 32 * MIB, f"{(big_rss - base) / MIB:.0f} MiB more for a 100 MiB modelDescription.xml"
    assert (base_ok, big_ok) == ("True", "False")


def test_a_zip_bomb_is_refused_before_extraction(fmu3, tmp_path):
    fmu = _copy(fmu3, tmp_path / "CableFmu.fmu")
    _append_zeros(fmu, "resources/zeros.bin", 1025)  # 1 GiB + 1 MiB of zeros, 1 MB packed
    with zipfile.ZipFile(fmu) as z:
        total = sum(i.file_size for i in z.infolist())
    assert _archive_problems(validate(fmu, only=[])) == [
        f"its zip entries unpack to {total:,} bytes, more than the 1,073,741,824 bytes allowed; nothing extracted"]


def test_an_entry_whose_header_lies_is_unpacked_no_further(fmu3, tmp_path):
    fmu = _copy(fmu3, tmp_path / "CableFmu.fmu")
    _append_zeros(fmu, "resources/zeros.bin", 1025, declared=MIB)  # 1 GiB + 1 MiB of zeros, 1 MiB declared
    assert _archive_problems(validate(fmu, only=[])) == ["zip entry resources/zeros.bin is corrupt (bad CRC-32)"]


def _many_entries(fmu: Path, count: int, name_length: int = 0) -> None:
    with zipfile.ZipFile(fmu, "a") as z:
        for i in range(count):
            z.writestr(f"resources/many/{i:0{max(name_length, 5)}d}", b"")


def _declare_entries(fmu: Path, count: int) -> None:
    """The end record (the last 22 bytes: no comment) claims ``count`` entries."""
    data = bytearray(fmu.read_bytes())
    struct.pack_into("<HH", data, len(data) - 22 + 8, count, count)
    fmu.write_bytes(bytes(data))


@pytest.mark.parametrize("case", ["entries", "entries, end record lies", "central directory"])
def test_an_archive_with_too_many_entries_is_refused(fmu3, tmp_path, case):
    fmu = _copy(fmu3, tmp_path / "CableFmu.fmu")
    if case == "central directory":
        _many_entries(fmu, 180, name_length=60_000)  # 180 entries, 10.8 MB of names
    else:
        _many_entries(fmu, 10_001)
    with zipfile.ZipFile(fmu) as z:
        count = len(z.infolist())
    if case == "entries, end record lies":
        _declare_entries(fmu, 21)
    expected = {
        "entries": f"the zip archive declares {count:,} entries, more than the 10,000 allowed; nothing extracted",
        "entries, end record lies": f"the zip archive holds {count:,} entries, more than the 10,000 allowed; "
                                    f"nothing extracted",
        "central directory": "the zip archive's central directory is ",
    }[case]
    (message,) = _archive_problems(validate(fmu, only=[]))
    assert message.startswith(expected), message
    if case == "central directory":
        assert message.endswith("bytes, more than the 10,240,000 bytes allowed; nothing extracted")


# -- damage --------------------------------------------------------------------------------------
@pytest.mark.parametrize("entry", [BINARY, "modelDescription.xml"])
def test_a_bad_crc_is_a_problem_not_an_internal_error(fmu3, tmp_path, capsys, entry):
    drop = {entry.replace("/", "__").replace(".", "_dot_"): None}
    fmu = _copy(fmu3, tmp_path / "CableFmu.fmu", **drop)
    with zipfile.ZipFile(fmu3) as z:
        _append(fmu, entry, z.read(entry), compress_type=zipfile.ZIP_STORED)
    _flip(fmu, entry, at=1000)
    assert main(["validate", str(fmu)]) == 1
    captured = capsys.readouterr()
    assert f"        CableFmu.fmu: zip entry {entry} is corrupt (bad CRC-32)\n" in captured.out
    assert captured.err == ""
    if entry == BINARY:  # what was written of it is gone: nothing half-extracted is loaded
        assert "the binary for this platform is missing" in captured.out
        lines = [line.split() for line in captured.out.splitlines()]
        assert {words[0] for words in lines if words[1:2] and words[1] in CHECKS} == {"skip"}


def test_a_broken_deflate_stream_is_a_problem(fmu3, tmp_path):
    fmu = _copy(fmu3, tmp_path / "CableFmu.fmu")
    _flip(fmu, "resources/cable_fmu.py", at=200)
    (message,) = _archive_problems(validate(fmu, only=[]))
    assert message.startswith("zip entry resources/cable_fmu.py is corrupt ("), message


@pytest.mark.parametrize("cut, status, says", [
    ("the end", 2, "is not an FMU (not a zip archive)"),                  # no end record: not a zip at all
    ("the middle", 1, "CableFmu.fmu: the zip archive is corrupt ("),       # the end record, nothing it points to
    ("the central directory", 1, "CableFmu.fmu: the zip archive is corrupt ("),
])
def test_a_truncated_archive_is_a_clean_report(fmu3, tmp_path, capsys, cut, status, says):
    data = Path(fmu3).read_bytes()
    with zipfile.ZipFile(fmu3) as z:
        directory = z.start_dir
    end = data[-22:]
    assert end[:4] == b"PK\x05\x06"
    data = {"the end": data[:len(data) // 2], "the middle": data[:len(data) // 2] + end,
            "the central directory": data[:directory + (len(data) - 22 - directory) // 2] + end}[cut]
    fmu = tmp_path / "CableFmu.fmu"
    fmu.write_bytes(data)
    assert main(["validate", str(fmu)]) == status
    captured = capsys.readouterr()
    assert says in (captured.err if status == 2 else captured.out)
    assert "internal error" not in captured.err and "Traceback" not in captured.err
