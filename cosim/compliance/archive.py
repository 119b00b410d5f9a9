"""The FMU's zip archive, read as untrusted input: bounded in entries, bytes and paths.

``cosim validate`` checks FMUs that users download. Before the central directory is
parsed, its declared entry count and size are capped; before anything is read, the
entries' declared unpacked sizes are. modelDescription.xml is read up to
:data:`MAX_XML_BYTES` and no further. Extraction copies each entry in chunks and counts
the bytes it really wrote, refuses paths that leave the folder and symbolic links, and
reports a damaged entry (bad CRC-32, broken deflate stream) as a problem of
``fmu.archive``, removing what it had written of it.
"""
from __future__ import annotations

import os
import stat
import zipfile
import zlib
from contextlib import contextmanager, suppress
from pathlib import Path

from .report import Problem

CHECK = "fmu.archive"
MD = "modelDescription.xml"
MAX_XML_BYTES = 16 * 2**20        # modelDescription.xml, unpacked [bytes]
MAX_ENTRIES = 10_000              # zip entries
MAX_DIRECTORY_BYTES = MAX_ENTRIES * 1024  # the central directory, which zipfile parses whole [bytes]
MAX_UNPACKED_BYTES = 2**30        # every entry together, unpacked [bytes]
CHUNK = 2**20                     # bytes copied at a time
# what reading a damaged entry raises: bad CRC or header, broken deflate stream, data ending
# early, an unknown compression method, an encrypted entry
DAMAGE = (zipfile.BadZipFile, zlib.error, EOFError, NotImplementedError, RuntimeError)


class ArchiveError(ValueError):
    """The archive cannot be checked any further; ``problem`` says why."""

    def __init__(self, problem: Problem):
        super().__init__(problem.message)
        self.problem = problem


def _bytes(n: int) -> str:
    return f"{n:,} bytes"


def _damage(fmu: Path, name: str, e: Exception) -> Problem:
    """``zip entry NAME is corrupt (...)``, located at the FMU file."""
    reason = "bad CRC-32" if "CRC" in str(e) else (str(e) or type(e).__name__)
    return Problem(CHECK, fmu.name, f"zip entry {name} is corrupt ({reason})")


@contextmanager
def open_fmu(fmu: Path):
    """The FMU as a :class:`zipfile.ZipFile`, once its size limits hold; else :class:`ArchiveError`.

    The entry count and the central directory's size come from the end record, before
    zipfile parses the directory (it holds every entry in memory); the unpacked sizes are
    the entries' declared ones (reading stops at those, and ``extract`` counts again).
    """
    def refuse(message: str):
        return ArchiveError(Problem(CHECK, fmu.name, message + "; nothing extracted"))

    with open(fmu, "rb") as f:
        try:
            end = zipfile._EndRecData(f)  # the end record as zipfile reads it, zip64 included
        except (*DAMAGE, OSError, ValueError) as e:  # a zip64 locator that spans disks, ...
            raise refuse(f"the zip archive is corrupt ({e})") from None
    if end is None:
        raise refuse("the zip archive has no end record (truncated?)")
    entries, directory = end[zipfile._ECD_ENTRIES_TOTAL], end[zipfile._ECD_SIZE]
    if entries > MAX_ENTRIES:
        raise refuse(f"the zip archive declares {entries:,} entries, more than the {MAX_ENTRIES:,} allowed")
    if directory > MAX_DIRECTORY_BYTES:
        raise refuse(f"the zip archive's central directory is {_bytes(directory)}, more than the "
                     f"{_bytes(MAX_DIRECTORY_BYTES)} allowed")
    try:
        z = zipfile.ZipFile(fmu)
    except (*DAMAGE, OSError, ValueError) as e:
        raise refuse(f"the zip archive is corrupt ({e})") from None
    with z:
        members = z.infolist()
        if len(members) > MAX_ENTRIES:
            raise refuse(f"the zip archive holds {len(members):,} entries, more than the {MAX_ENTRIES:,} allowed")
        total = sum(m.file_size for m in members)
        if total > MAX_UNPACKED_BYTES:
            raise refuse(f"its zip entries unpack to {_bytes(total)}, more than the {_bytes(MAX_UNPACKED_BYTES)} "
                         f"allowed")
        yield z


def read_model_description(fmu: Path) -> bytes:
    """modelDescription.xml, at most :data:`MAX_XML_BYTES` of it; :class:`ArchiveError` if it cannot be read."""
    with open_fmu(fmu) as z:
        try:
            member = z.getinfo(MD)
        except KeyError:
            raise ArchiveError(Problem("xml.fmpy", fmu.name, f"the FMU has no {MD}")) from None
        too_big = f"zip entry {MD} unpacks to {{}}, more than the {_bytes(MAX_XML_BYTES)} allowed; not read"
        if member.file_size > MAX_XML_BYTES:
            raise ArchiveError(Problem(CHECK, fmu.name, too_big.format(_bytes(member.file_size))))
        try:
            with z.open(member) as f:
                xml = f.read(MAX_XML_BYTES + 1)  # one byte more than allowed: a lying header shows
        except (*DAMAGE, OSError) as e:  # OSError: an entry's offset before the file's start (EINVAL)
            raise ArchiveError(_damage(fmu, MD, e)) from None
    if len(xml) > MAX_XML_BYTES:
        raise ArchiveError(Problem(CHECK, fmu.name, too_big.format("more bytes than its header declares")))
    return xml


def extract(fmu: Path, dest: Path) -> list[Problem]:
    """Extract ``fmu`` into ``dest`` (regular files and folders only); the problems found on the way."""
    problems, written = [], 0
    dest.mkdir(parents=True, exist_ok=True)
    inside = os.path.realpath(dest)
    with open_fmu(fmu) as z:
        for member in z.infolist():
            name = member.filename
            target = dest / name
            if name.startswith(("/", "\\")) or ".." in Path(name).parts \
                    or not os.path.realpath(target).startswith(inside + os.sep):
                problems.append(Problem(CHECK, name, "the path leaves the FMU's folder; not extracted"))
                continue
            if stat.S_ISLNK(member.external_attr >> 16):
                problems.append(Problem(CHECK, name, "is a symbolic link; not extracted (an FMU holds files only)"))
                continue
            try:
                if member.is_dir():
                    target.mkdir(parents=True, exist_ok=True)
                    continue
                target.parent.mkdir(parents=True, exist_ok=True)
                # a streaming copy that counts what it writes: the declared sizes may lie
                with z.open(member) as src, open(target, "wb") as out:
                    while chunk := src.read(CHUNK):
                        written += len(chunk)
                        if written > MAX_UNPACKED_BYTES:
                            raise _TooBig
                        out.write(chunk)
            except _TooBig:
                _remove(target)
                problems.append(Problem(CHECK, fmu.name, f"the zip entries unpack to more than the "
                                        f"{_bytes(MAX_UNPACKED_BYTES)} allowed (more than declared); "
                                        f"extraction stopped at {name}"))
                break
            except DAMAGE as e:
                _remove(target)
                problems.append(_damage(fmu, name, e))
            except OSError as e:
                _remove(target)
                problems.append(Problem(CHECK, name, f"cannot be extracted: {e}"))
    return problems


class _TooBig(Exception):
    """More bytes unpacked than :data:`MAX_UNPACKED_BYTES`."""


def _remove(path: Path) -> None:
    """Remove the part of an entry that was written (there may be none)."""
    with suppress(OSError):
        path.unlink()
