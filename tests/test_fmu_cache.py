"""The FMU cache: entries reused while intact, rebuilt when damaged, and pruned to the ones used last."""
import os
import zipfile

from cosim import fmu_cache


def _entry(path, mtime=None):
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("modelDescription.xml", "<fmiModelDescription/>")
    if mtime is not None:
        os.utime(path, (mtime, mtime))
    return path


def _fake_build(calls):
    def build(folder):
        calls.append(folder)
        return _entry(os.path.join(folder, "built.fmu"))
    return build


def test_a_new_entry_keeps_only_the_entries_of_its_kind_used_last(tmp_path):
    old = [_entry(tmp_path / f"CableFmu-n3-{i:016x}.fmu", mtime=1_000_000 + i) for i in range(6)]
    other_n = _entry(tmp_path / "CableFmu-n5-0000000000000000.fmu", mtime=1)
    other_kind = _entry(tmp_path / "CableController-n3-0000000000000000.fmu", mtime=1)
    light = _entry(tmp_path / "CableFmu-n3-light-0000000000000000.fmu", mtime=1)  # a kind of its own
    calls = []
    target = fmu_cache._cached(tmp_path / "CableFmu-n3-ffffffffffffffff.fmu", _fake_build(calls))
    assert len(calls) == 1 and target.is_file()
    assert light.is_file()
    kept = sorted(p.name for p in tmp_path.glob("CableFmu-n3-*.fmu") if "-light-" not in p.name)
    assert len(kept) == fmu_cache.KEEP
    # the new one and the KEEP - 1 used last of the others
    assert kept == sorted([target.name] + [p.name for p in old[-(fmu_cache.KEEP - 1):]])
    assert other_n.is_file() and other_kind.is_file()  # other N, other FMU, the light FMU: untouched
    assert not list(tmp_path.glob(".build-*"))


def test_a_reused_entry_is_not_rebuilt_and_becomes_the_one_used_last(tmp_path):
    entries = [_entry(tmp_path / f"CableFmu-n3-{i:016x}.fmu", mtime=1_000_000 + i) for i in range(fmu_cache.KEEP + 2)]
    oldest = entries[0]
    calls = []
    inode = oldest.stat().st_ino
    assert fmu_cache._cached(oldest, _fake_build(calls)) == oldest
    assert calls == [] and oldest.stat().st_ino == inode  # used as it is
    # now the one used last: it stays, and the oldest of the others go
    assert sorted(tmp_path.glob("CableFmu-n3-*.fmu")) == sorted([oldest] + entries[-(fmu_cache.KEEP - 1):])


def test_a_damaged_entry_is_rebuilt(tmp_path):
    target = tmp_path / "CableFmu-n3-0000000000000001.fmu"
    target.write_bytes(_entry(tmp_path / "x.zip").read_bytes()[:20])
    calls = []
    fmu_cache._cached(target, _fake_build(calls))
    assert len(calls) == 1 and fmu_cache._intact(target)
