"""A fuzz test of `cosim validate`'s readers: whatever the modelDescription's attributes, the ELF
headers or the zip entries hold, the readers give a report (or the one usage error), never
an exception of their own (issue 21).

Each reader gets a few hundred mutated inputs from hypothesis, in a few seconds: the
modelDescription's attributes through :func:`read_model_info` and the static checks (and the
time grid every dynamic check uses), the ELF's header and section table through the symbol
reader, and whole FMUs with extra, odd or damaged zip entries through :func:`validate`
without its dynamic checks.
"""
from __future__ import annotations

import io
import math
import struct
import zipfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cosim.compliance import UsageError, validate
from cosim.compliance.elf import ElfError, _exported
from cosim.compliance.harness import Context
from cosim.compliance.model import ModelError, ModelInfo, read_model_info
from cosim.compliance.static import (check_capabilities, check_default_experiment, check_start_values, check_units,
                                     check_value_references, required_functions)
from test_validate import THIRD_PARTY, _build_first_order

XML = (THIRD_PARTY / "modelDescription.xml").read_bytes()
FAST = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])

# every attribute read_model_info reads, by the element that holds it (lxml's path from the root)
ATTRIBUTES = {
    ".": ["fmiVersion", "guid", "modelName"],
    "CoSimulation": ["modelIdentifier", "maxOutputDerivativeOrder", "canGetAndSetFMUstate", "canSerializeFMUstate",
                     "providesDirectionalDerivative", "canInterpolateInputs", "canRunAsynchronuously",
                     "canBeInstantiatedOnlyOncePerProcess"],
    "DefaultExperiment": ["startTime", "stopTime", "stepSize", "tolerance"],
    "UnitDefinitions/Unit": ["name"],
    "ModelVariables/ScalarVariable": ["name", "valueReference", "causality", "variability", "initial"],
    "ModelVariables/ScalarVariable/Real": ["start", "min", "max", "unit", "declaredType"],
}
TARGETS = [(path, name) for path, names in ATTRIBUTES.items() for name in names]

# what an attribute may hold: xs:double and xs:unsignedInt text at and beyond their limits, and any text
xml_text = st.text(st.characters(blacklist_categories=("Cs", "Cc")), max_size=12)
numbers = st.one_of(st.floats().map(repr), st.floats(width=32).map(str),
                    st.sampled_from(["1e308", "-1e308", "1e-320", "5e-324", "1.7976931348623157e308", "INF", "-INF",
                                     "NaN", " 1", "0x10", "1_000", "+0", "-0", "4294967296", "9" * 5000]),
                    st.integers(-2**70, 2**70).map(str))
values = st.one_of(numbers, xml_text)
edits = st.lists(st.tuples(st.sampled_from(TARGETS), st.integers(0, 5), values), min_size=1, max_size=6)


def _edited(changes) -> bytes:
    from lxml import etree

    root = etree.fromstring(XML)
    for (path, name), index, value in changes:
        found = [root] if path == "." else root.findall(path)
        if found:
            found[index % len(found)].set(name, value)
    return etree.tostring(root, xml_declaration=True, encoding="UTF-8")


@FAST
@given(edits)
def test_any_attribute_value_is_read_and_checked_without_an_exception(changes):
    try:
        info = read_model_info(_edited(changes))
    except ModelError:
        return
    info = ModelInfo.from_dict(info.to_dict())  # what a check's child process receives
    for check in (check_capabilities, check_units, check_value_references, check_start_values,
                  check_default_experiment):
        check(info)
    required_functions(info)
    t0, stop, h = Context(info, Path("."), None, {}).experiment
    assert all(math.isfinite(x) for x in (t0, stop, h)) and t0 < stop and 0 < h <= stop - t0, (t0, stop, h)
    assert max(info.max_output_derivative_order, 0) < 2**32


# -- the ELF reader --------------------------------------------------------------------------
@pytest.fixture(scope="module")
def first_order(tmp_path_factory) -> Path:
    return _build_first_order(tmp_path_factory.mktemp("fuzz"))


@pytest.fixture(scope="module")
def elf(first_order) -> bytes:
    with zipfile.ZipFile(first_order) as z:
        return z.read("binaries/linux64/FirstOrder.so")


HEADER_FIELDS = {"class": (4, 1), "byte order": (5, 1), "e_shoff": (0x28, 8), "e_shentsize": (0x3A, 2),
                 "e_shnum": (0x3C, 2)}
SECTION_FIELDS = {"sh_type": (4, 4), "sh_offset": (0x18, 8), "sh_size": (0x20, 8), "sh_link": (0x28, 4),
                  "sh_entsize": (0x38, 8)}


def _fields(data: bytes) -> list[tuple[int, int]]:
    """(offset, width) of every header field the reader uses: the ELF header's, and each section's
    (.dynsym and the string table it links listed first)."""
    shoff, = struct.unpack_from("<Q", data, 0x28)
    size, count = struct.unpack_from("<HH", data, 0x3A)
    heads = [shoff + i * size for i in range(count)]
    dynsym = next(at for at in heads if struct.unpack_from("<I", data, at + 4)[0] == 11)
    strtab = heads[struct.unpack_from("<I", data, dynsym + 0x28)[0]]
    order = [dynsym, strtab] + [at for at in heads if at not in (dynsym, strtab)]
    return list(HEADER_FIELDS.values()) + [(at + off, w) for at in order for off, w in SECTION_FIELDS.values()]


# a field overwritten (one the reader uses, or any bytes anywhere) with a value, extremes likely
field_values = st.one_of(st.sampled_from([0, 1, 2**31, 2**32 - 1, 2**63, 2**64 - 1]), st.integers(0, 2**64 - 1))
patches = st.lists(st.tuples(st.one_of(st.integers(0, 24).map(lambda i: ("field", i)),
                                       st.integers(0, 2**24).map(lambda i: ("anywhere", i))),
                             st.sampled_from([1, 2, 4, 8]), field_values), min_size=1, max_size=4)


@FAST
@given(patches=patches)
def test_any_elf_header_is_read_or_refused_as_damaged(elf, patches):
    data = bytearray(elf)
    fields = _fields(elf)
    for (kind, i), width, value in patches:
        if kind == "field":
            at, width = fields[i % len(fields)]
        else:
            at = i % (len(data) - width)
        data[at:at + width] = (value % 2**(8 * width)).to_bytes(width, "little")
    try:
        names = _exported("FirstOrder.so", bytes(data))
    except ElfError:
        return
    assert all(isinstance(n, str) for n in names)


# -- the zip entries -------------------------------------------------------------------------
names = st.one_of(st.sampled_from(["modelDescription.xml", "binaries/linux64/FirstOrder.so", "binaries/",
                                   "../x", "/abs", "a\\b", "binaries/linux64/FirstOrder.so/x", "resources/./r",
                                   "documentation/" + "d" * 300]),
                  st.text(st.characters(blacklist_characters="\x00", blacklist_categories=("Cs",)), min_size=1, max_size=20))
entries = st.lists(st.tuples(names, st.binary(max_size=64),
                             st.sampled_from([zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED, zipfile.ZIP_BZIP2,
                                              zipfile.ZIP_LZMA]),
                             st.integers(0, 2**32 - 1)), max_size=4)
damage = st.one_of(st.none(), st.tuples(st.sampled_from(["flip", "cut", "zip64"]), st.integers(0, 2**31)))


@pytest.mark.filterwarnings("ignore:Duplicate name")
@settings(FAST, max_examples=40)
@given(extra=entries, damage=damage)
def test_any_zip_is_a_report_or_the_one_usage_error(first_order, tmp_path, extra, damage):
    buf = io.BytesIO()
    with zipfile.ZipFile(first_order) as zin, zipfile.ZipFile(buf, "w") as zout:
        for item in zin.infolist():
            zout.writestr(item, zin.read(item.filename))
        for name, data, method, attr in extra:
            info = zipfile.ZipInfo(name)
            info.compress_type, info.external_attr = method, attr
            zout.writestr(info, data)
    data = bytearray(buf.getvalue())
    if damage is not None:
        how, at = damage
        at %= len(data)
        if how == "flip":
            data[at] ^= 0xFF
        elif how == "cut":
            del data[at:]
        else:  # a zip64 locator before the end record: its disk, offset and disk count from ``at``
            end = data.rfind(b"PK\x05\x06")
            data[end:end] = struct.pack("<4sLQL", b"PK\x06\x07", at % 3, at, at % 5)
    fmu = tmp_path / "Fuzzed.fmu"
    fmu.write_bytes(bytes(data))
    try:
        report = validate(fmu, only=[])
    except UsageError:
        return
    assert not [p for p in report.problems if "raised" in p.message]
