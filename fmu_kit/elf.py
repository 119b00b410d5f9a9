"""What an ELF file needs, read from the file itself: its NEEDED libraries, its symbol versions, the host floor.

Standard library only, and no import of the package: ``setup.py`` loads this file alone to tag
the wheel with the glibc the launcher binary needs.
"""
from __future__ import annotations

import re
import struct
import tempfile
import zipfile
from pathlib import Path

PLATFORM_DIR = "binaries/linux64"

# -- ELF: what a shared library needs ------------------------------------------------------------

SHT_DYNAMIC, SHT_GNU_VERNEED = 6, 0x6FFFFFFE
DT_NEEDED, DT_SONAME = 1, 14


def _elf_sections(data: bytes, path) -> list[tuple]:
    """Section headers ``(name, type, flags, addr, offset, size, link, info, addralign, entsize)``."""
    if data[:4] != b"\x7fELF" or data[4] != 2 or data[5] != 1:
        raise ValueError(f"{path} is not a 64-bit little-endian ELF file")
    shoff, = struct.unpack_from("<Q", data, 0x28)
    shentsize, shnum = struct.unpack_from("<HH", data, 0x3A)
    return [struct.unpack_from("<IIQQQQIIQQ", data, shoff + i * shentsize) for i in range(shnum)]


def _string(data: bytes, offset: int) -> str:
    return data[offset:data.index(b"\0", offset)].decode("ascii", "replace")


def _dynamic(path) -> list[tuple[int, str]]:
    """``(tag, string)`` of the DT_NEEDED and DT_SONAME entries of ``.dynamic``."""
    data = Path(path).read_bytes()
    sections = _elf_sections(data, path)
    out = []
    for s in sections:
        if s[1] != SHT_DYNAMIC:
            continue
        strtab = sections[s[6]][4]
        for pos in range(s[4], s[4] + s[5], 16):
            tag, value = struct.unpack_from("<qQ", data, pos)
            if tag in (DT_NEEDED, DT_SONAME):
                out.append((tag, _string(data, strtab + value)))
    return out


def needed_libraries(path) -> list[str]:
    """The shared libraries an ELF file names as NEEDED (what ``objdump -p`` lists)."""
    return [name for tag, name in _dynamic(path) if tag == DT_NEEDED]


def soname(path) -> str:
    return next((name for tag, name in _dynamic(path) if tag == DT_SONAME), "")


def needed_versions(path) -> dict[str, set[str]]:
    """Library -> the symbol versions an ELF file needs from it (``.gnu.version_r``).

    These are the versions ``objdump -T`` shows on the file's undefined symbols, e.g.
    ``{"libc.so.6": {"GLIBC_2.2.5", "GLIBC_2.34"}}``.
    """
    data = Path(path).read_bytes()
    sections = _elf_sections(data, path)
    out: dict[str, set[str]] = {}
    for s in sections:
        if s[1] != SHT_GNU_VERNEED:
            continue
        strtab = sections[s[6]][4]
        pos = s[4]
        for _ in range(s[7]):  # sh_info: number of Verneed entries
            _, count, file, aux, following = struct.unpack_from("<HHIII", data, pos)
            versions = out.setdefault(_string(data, strtab + file), set())
            apos = pos + aux
            for _ in range(count):
                _, _, _, name, anext = struct.unpack_from("<IHHII", data, apos)
                versions.add(_string(data, strtab + name))
                apos += anext
            pos += following
    return out


def _version_key(version: str) -> tuple[int, ...]:
    return tuple(int(x) for x in re.findall(r"\d+", version))


def host_floor(fmu_dir) -> dict[str, dict[str, str]]:
    """The newest ``GLIBC`` and ``GLIBCXX`` version that each ELF file under ``binaries/linux64`` needs.

    ``fmu_dir`` is an extracted FMU or an ``.fmu`` file. Returns zip path ->
    ``{"GLIBC": "2.35", "GLIBCXX": "3.4.30"}`` (a key is absent where the file needs
    none), plus ``"all"``, the highest over every file: what the host machine must have.
    """
    fmu_dir = Path(fmu_dir)
    if fmu_dir.is_file():
        with tempfile.TemporaryDirectory(prefix="fmu_floor_") as tmp:
            with zipfile.ZipFile(fmu_dir) as z:
                z.extractall(tmp)
            return host_floor(tmp)
    out: dict[str, dict[str, str]] = {}
    overall: dict[str, str] = {}
    for path in sorted((fmu_dir / PLATFORM_DIR).rglob("*.so*")):
        if not path.is_file() or path.read_bytes()[:4] != b"\x7fELF":
            continue
        floor: dict[str, str] = {}
        for versions in needed_versions(path).values():
            for v in versions:
                prefix, _, number = v.partition("_")
                if prefix in ("GLIBC", "GLIBCXX") and number[:1].isdigit():
                    if prefix not in floor or _version_key(number) > _version_key(floor[prefix]):
                        floor[prefix] = number
        out[path.relative_to(fmu_dir).as_posix()] = floor
        for prefix, number in floor.items():
            if prefix not in overall or _version_key(number) > _version_key(overall[prefix]):
                overall[prefix] = number
    out["all"] = overall
    return out


# the libstdc++ of GCC releases (GLIBCXX_ version -> GCC) and Linux releases (glibc, GLIBCXX_)
GCC_OF_GLIBCXX = {"3.4.28": "10", "3.4.29": "11", "3.4.30": "12", "3.4.31": "13"}
DISTRIBUTIONS = (("Ubuntu 20.04", "2.31", "3.4.28"), ("Debian 11", "2.31", "3.4.28"),
                 ("RHEL 9", "2.34", "3.4.29"), ("Ubuntu 22.04", "2.35", "3.4.30"),
                 ("Debian 12", "2.36", "3.4.30"))


def describe_floor(floor: dict[str, str]) -> str:
    """The host floor in words, e.g. ``{"GLIBC": "2.35", "GLIBCXX": "3.4.30"}`` ->
    "glibc >= 2.35 and libstdc++ from GCC >= 12 (GLIBCXX_3.4.30): Ubuntu 22.04, Debian 12 and newer"."""
    parts = []
    if "GLIBC" in floor:
        parts.append(f"glibc >= {floor['GLIBC']}")
    if "GLIBCXX" in floor:
        gcc = GCC_OF_GLIBCXX.get(floor["GLIBCXX"])
        parts.append(f"libstdc++ from GCC >= {gcc} (GLIBCXX_{floor['GLIBCXX']})" if gcc
                     else f"libstdc++ with GLIBCXX_{floor['GLIBCXX']}")
    glibc, glibcxx = _version_key(floor.get("GLIBC", "0")), _version_key(floor.get("GLIBCXX", "0"))
    fits = [name for name, g, x in DISTRIBUTIONS if _version_key(g) >= glibc and _version_key(x) >= glibcxx]
    text = " and ".join(parts) or "no versioned C library symbols"
    return f"{text}: {', '.join(fits)} and newer" if fits else text
