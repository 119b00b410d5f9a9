"""The dynamic symbols a shared library exports, read from its ELF file without loading it."""
from __future__ import annotations

import mmap
import os
import struct

SHT_DYNSYM = 11
SHN_UNDEF = 0
STB_GLOBAL, STB_WEAK, STB_GNU_UNIQUE = 1, 2, 10
STV_DEFAULT, STV_PROTECTED = 0, 3


class ElfError(ValueError):
    """Not an ELF shared library, or one without a dynamic symbol table."""


def exported_symbols(path) -> set[str]:
    """Names of the defined, globally visible symbols in ``.dynsym`` (what ``dlsym`` can find)."""
    with open(path, "rb") as f:
        if os.fstat(f.fileno()).st_size < 6:
            raise ElfError(f"{path} is not an ELF file")
        # mapped, not read: only the pages that the headers and tables lie in are touched
        with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as data:
            return _exported(path, data)


def _exported(path, data) -> set[str]:
    """:func:`exported_symbols` of the file ``path``, whose bytes are ``data``.

    Every offset, size and count in the headers is checked against the file's length before
    it is used: a damaged or hostile header is an :class:`ElfError`, never an exception of
    another kind, nor a loop over more entries than the file can hold.
    """
    if data[:4] != b"\x7fELF":
        raise ElfError(f"{path} is not an ELF file")
    if data[4] not in (1, 2) or data[5] not in (1, 2):
        raise ElfError(f"{path}: unknown ELF class {data[4]} or byte order {data[5]}")
    is64, e = data[4] == 2, "<" if data[5] == 1 else ">"

    def damaged(what: str) -> ElfError:
        return ElfError(f"{path}: damaged ELF file ({what})")

    def table(offset: int, count: int, entsize: int, fmt: str, what: str) -> int:
        """The entry size of a table of ``count`` entries at ``offset``, once it lies inside the file."""
        need = struct.calcsize(fmt)
        if entsize < need:
            raise damaged(f"{what} entries of {entsize} bytes, fewer than the {need} of one entry")
        if offset + count * entsize > len(data):
            raise damaged(f"{what} at offset {offset:#x} ({count} entries of {entsize} bytes) runs past the end "
                          f"of the {len(data):,}-byte file")
        return entsize

    try:
        if is64:
            shoff, = struct.unpack_from(e + "Q", data, 0x28)
            shentsize, shnum = struct.unpack_from(e + "HH", data, 0x3A)
            sh_fmt, sym_fmt = e + "IIQQQQIIQQ", e + "IBBHQQ"
        else:
            shoff, = struct.unpack_from(e + "I", data, 0x20)
            shentsize, shnum = struct.unpack_from(e + "HH", data, 0x2E)
            sh_fmt, sym_fmt = e + "IIIIIIIIII", e + "IIIBBH"
        table(shoff, shnum, shentsize, sh_fmt, "the section header table")
        sections = [struct.unpack_from(sh_fmt, data, shoff + i * shentsize) for i in range(shnum)]
        dynsym = next((s for s in sections if s[1] == SHT_DYNSYM), None)
        if dynsym is None:
            raise ElfError(f"{path} has no dynamic symbol table")
        # (name, type, flags, addr, offset, size, link, info, addralign, entsize)
        offset, size, link, entsize = dynsym[4], dynsym[5], dynsym[6], dynsym[9]
        entsize = table(offset, 0, entsize or struct.calcsize(sym_fmt), sym_fmt, ".dynsym")
        table(offset, size // entsize, entsize, sym_fmt, ".dynsym")
        if link >= len(sections):
            raise damaged(f".dynsym links section {link}, of {len(sections)}")
        strtab_offset = sections[link][4]
        names = set()
        for pos in range(offset, offset + size - entsize + 1, entsize):
            fields = struct.unpack_from(sym_fmt, data, pos)
            if is64:
                name, info, other, shndx = fields[0], fields[1], fields[2], fields[3]
            else:
                name, info, other, shndx = fields[0], fields[3], fields[4], fields[5]
            if shndx == SHN_UNDEF or info >> 4 not in (STB_GLOBAL, STB_WEAK, STB_GNU_UNIQUE):
                continue
            if other & 3 not in (STV_DEFAULT, STV_PROTECTED):
                continue
            start = strtab_offset + name
            end = data.find(b"\0", start) if start < len(data) else -1
            if end < 0:
                raise ElfError(f"{path}: damaged ELF file (a symbol name has no end)")
            names.add(data[start:end].decode("ascii", "replace"))
    except (struct.error, IndexError, OverflowError) as err:
        raise damaged(err) from None
    return names
