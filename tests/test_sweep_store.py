"""The sweep store: a damaged ``summary.csv`` is repaired on resume, each run recorded exactly once.

One tiny real sweep (9 in-process runs of 0.5 s, one case failing, one case label with a
comma and quotes) is run once; copies of its folder are damaged in many
ways and resumed. The ``worker`` column (host:pid) tells a re-run row from an original.
"""
from __future__ import annotations

import csv
import shutil

import pytest

from test_sweep import PAPER, cosim, rows, spec_text

RUNS = 9
HEADER_LINES = 1


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """The tiny sweep, run once: (spec path, folder, the summary's lines as bytes)."""
    tmp = tmp_path_factory.mktemp("store")
    spec = tiny_spec(tmp / "store.toml", 'paper, "nominal"')
    out = tmp / "base"
    resume(spec, out)
    lines = (out / "summary.csv").read_bytes().splitlines(keepends=True)
    assert len(lines) == HEADER_LINES + RUNS
    assert sum(1 for x in rows(out) if x["status"] == "failed") == 3
    return spec, out, lines


def tiny_spec(path, label, values=(0.09, 0.1, 0.11)):
    """Three cases (one labelled ``label``, one failing at t = 0.18 s) x ``values`` of the plant's mass."""
    path.write_text(spec_text(
        sweep={"name": "store", "base": str(PAPER),
               "metrics": ["final_abs_error", "max_abs_error_after_transient", "steps"]},
        set={"simulation.backend": "inprocess", "simulation.stop": 0.5},
        case=[{"label": label, "set": {"controller.law": "boundary_layer"}},
              {"label": "eq", "set": {"controller.law": "equivalent"}},
              # an unstable sampled loop (reach rate 1e5 /s at h = 1e-3 s) diverges at t = 0.18 s: a failed row
              {"label": "diverge", "set": {"controller.law": "equivalent", "controller.reach_rate": 1e5}}],
        grid=[{"key": "plant.m_c", "values": list(values)}]))
    return path


def resume(spec, out, status=0):
    """``cosim sweep spec --out out`` on one worker; the finished process."""
    r = cosim("sweep", spec, "--out", out, "--workers", "1", "--no-progress", "--no-figures")
    assert r.returncode == status, r.stderr
    return r


def sub(line: bytes, old: bytes, new: bytes) -> bytes:
    assert old in line
    return line.replace(old, new, 1)


def run_id(line: bytes) -> str:
    return line.split(b",", 1)[0].decode()


def worker(line: bytes) -> bytes:
    return line.split(b",")[-2]


# Each damage takes the summary's lines (header first) and returns the damaged lines, the
# damaged lines' numbers (1 = the header) and the run ids that must run again.
def stray_quote(lines):
    lines[4] = sub(lines[4], b",ok,", b',o"k,')
    return lines, [5], {run_id(lines[4])}


def quote_spanning_lines(lines):
    # a quote opened and not closed on its line: a CSV reader would read on into the next rows
    lines[3] = sub(lines[3], worker(lines[3]), b'"' + worker(lines[3]))
    return lines, [4], {run_id(lines[3])}


def torn_then_newline(lines):
    torn = lines[5][:40] + b"\n"
    lines[5:6] = [torn]
    return lines, [6], {run_id(torn)}


def torn_glued_to_next(lines):
    rerun = {run_id(lines[2]), run_id(lines[3])}
    lines[2:4] = [lines[2][:33] + lines[3]]  # a row cut short, and the next row written onto its end
    return lines, [3], rerun


def field_too_few(lines):
    lines[2] = lines[2].rsplit(b",", 1)[0] + b"\n"
    return lines, [3], {run_id(lines[2])}


def field_too_many(lines):
    lines[8] = lines[8].rstrip(b"\n") + b",extra\n"
    return lines, [9], {run_id(lines[8])}


def not_a_number(lines):
    fields = lines[4].split(b",")
    fields[-6] = b"0.1x4"  # final_abs_error
    lines[4] = b",".join(fields)
    return lines, [5], {run_id(lines[4])}


def bad_status(lines):
    lines[5] = sub(lines[5], b",ok,", b",okay,")
    return lines, [6], {run_id(lines[5])}


def not_the_plans_parameters(lines):
    lines[6] = sub(lines[6], b",0.11,", b",0.12,")
    return lines, [7], {run_id(lines[6])}


def duplicate(lines):
    lines.insert(6, lines[2])
    return lines, [7], set()


def unknown_run_id(lines):
    lines.insert(3, b"0123456789ab" + lines[3][12:])
    return lines, [4], set()


def truncated_last_line(lines):
    lines[-1] = lines[-1][:len(lines[-1]) // 2]
    return lines, [RUNS + 1], {run_id(lines[-1])}


def nul_byte(lines):
    lines[2] = sub(lines[2], b",ok,", b",o\x00k,")
    return lines, [3], {run_id(lines[2])}


def not_utf8(lines):
    lines[7] = lines[7][:-1] + b"\xff\xfe\n"
    return lines, [8], {run_id(lines[7])}


def empty_line(lines):
    lines.insert(5, b"\n")
    return lines, [6], set()


def several(lines):
    lines, _, a = stray_quote(lines)
    lines.insert(7, lines[1])          # a copy of the first row
    lines.insert(3, b"zz\n")           # garbage
    lines[-1] = lines[-1][:20]         # and a torn last line
    return lines, [4, 6, 9, RUNS + 3], a | {run_id(lines[-1])}


DAMAGES = [stray_quote, quote_spanning_lines, torn_then_newline, torn_glued_to_next, field_too_few,
           field_too_many, not_a_number, bad_status, not_the_plans_parameters, duplicate, unknown_run_id,
           truncated_last_line, nul_byte, not_utf8, empty_line, several]


def damaged_copy(base, tmp_path, damage):
    spec, out, lines = base
    copy = tmp_path / "out"
    shutil.copytree(out, copy)
    damaged, numbers, rerun = damage(list(lines))
    (copy / "summary.csv").write_bytes(b"".join(damaged))
    return copy, damaged, numbers, rerun


@pytest.mark.parametrize("damage", DAMAGES, ids=[d.__name__ for d in DAMAGES])
def test_a_damaged_summary_is_repaired_and_only_its_damaged_runs_run_again(base, tmp_path, damage):
    spec, out, original = base
    copy, damaged, numbers, rerun = damaged_copy(base, tmp_path, damage)
    r = resume(spec, copy)
    n = len(numbers)
    note = [line for line in r.stderr.splitlines() if "repaired" in line]
    assert note == [f"cosim sweep: repaired {copy / 'summary.csv'}: {n} damaged row{'s' if n > 1 else ''} "
                    f"(line{'s' if n > 1 else ''} {', '.join(map(str, numbers))}) moved to summary.damaged.csv; "
                    f"{len(rerun)} run{'s' if len(rerun) != 1 else ''} will be re-run"]
    assert f"{RUNS - len(rerun)} already" in r.stdout and "0 missing" in r.stdout
    # each planned run exactly once, one physical line each
    got = rows(copy)
    assert sorted(x["run_id"] for x in got) == sorted(run_id(x) for x in original[1:])
    assert len((copy / "summary.csv").read_bytes().splitlines()) == HEADER_LINES + RUNS
    # only the damaged runs ran again; the other rows are kept byte for byte, in their order
    first = worker(original[1]).decode()
    assert {x["run_id"] for x in got if x["worker"] != first} == rerun
    kept = (copy / "summary.csv").read_bytes().splitlines(keepends=True)[HEADER_LINES:RUNS - len(rerun) + 1]
    assert kept == [x for x in original[1:] if run_id(x) not in rerun]
    # the damaged lines are in summary.damaged.csv, verbatim, each after a note naming its line
    moved = (copy / "summary.damaged.csv").read_bytes()
    for number in numbers:
        line = damaged[number - 1]
        assert f"# line {number}: ".encode() in moved
        assert (line if line.endswith(b"\n") else line + b"\n") in moved


@pytest.mark.parametrize("damage", [stray_quote, several], ids=["stray_quote", "several"])
def test_a_second_resume_finds_nothing_to_repair_and_nothing_to_run(base, tmp_path, damage):
    spec = base[0]
    copy = damaged_copy(base, tmp_path, damage)[0]
    assert "repaired" in resume(spec, copy).stderr
    after, moved = (copy / "summary.csv").read_bytes(), (copy / "summary.damaged.csv").read_bytes()
    again = resume(spec, copy)
    assert "repaired" not in again.stderr
    assert f"{RUNS} already" in again.stdout and "0 ok and 0 failed now, 0 missing" in again.stdout
    assert (copy / "summary.csv").read_bytes() == after and (copy / "summary.damaged.csv").read_bytes() == moved


def test_figures_are_drawn_from_every_good_row(base, tmp_path, monkeypatch):
    from cosim.study import LocalPool, execute, plan
    from cosim.study import figures

    spec = base[0]
    copy = damaged_copy(base, tmp_path, stray_quote)[0]
    drawn = []
    monkeypatch.setattr(figures, "make_figures", lambda spec, rows, out: drawn.append(rows) or [])
    report = execute(plan(spec, copy), LocalPool(1), progress=False)
    assert report.missing == 0 and report.before == RUNS - 1 and report.ok == 1
    assert "1 damaged row (line 5)" in report.repaired
    assert len(drawn) == 1 and sorted(r["run_id"] for r in drawn[0]) == sorted(run_id(x) for x in base[2][1:])


def test_a_resume_reads_the_summary_whole_once_before_it_runs(base, tmp_path, monkeypatch):
    """The folder checks of plan() and open() read only the header line; the one scan finds the rows."""
    from cosim.study import LocalPool, execute, plan
    from cosim.study.summary import SummaryCsv

    spec = base[0]
    copy = damaged_copy(base, tmp_path, stray_quote)[0]
    scans, scan = [], SummaryCsv.scan
    monkeypatch.setattr(SummaryCsv, "scan", lambda self: scans.append(self.path) or scan(self))
    report = execute(plan(spec, copy), LocalPool(1), progress=False, figures=False)
    assert report.before == RUNS - 1 and report.ok == 1 and "1 damaged row (line 5)" in report.repaired
    assert scans == [copy / "summary.csv"]


@pytest.mark.parametrize("header", [
    b'"run_id","index","status","case"\n',                        # another column set
    b'"run_id","index","status","case","controller.law","plant.g","plant.m_c","final_abs_error",'
    b'"max_abs_error_after_transient","rms_error","steps","seconds","worker","error"\n',   # one column more
    b'"run_id","ind\xffex"\n',                                    # not UTF-8
    b'"run_id,"index"\n',                                         # bad quoting
    None,                                                         # missing: the first row is data
])
def test_a_header_that_is_not_this_sweeps_is_refused_naming_the_line(base, tmp_path, header):
    spec, out, lines = base
    copy = tmp_path / "out"
    shutil.copytree(out, copy)
    body = (header or b"") + b"".join(lines[1:])
    (copy / "summary.csv").write_bytes(body)
    r = resume(spec, copy, status=2)
    assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr
    assert f"{copy / 'summary.csv'}, line 1: expected the header of this sweep's 14 columns" in r.stderr
    assert (copy / "summary.csv").read_bytes() == body and not (copy / "summary.damaged.csv").exists()


@pytest.mark.parametrize("text, rerun", [
    (b"", RUNS),                                                   # empty: nothing to lose, all run
    (None, 0),                                                     # the header unquoted, as a spreadsheet saves it
])
def test_a_header_in_another_spelling_or_an_empty_file_is_rewritten(base, tmp_path, text, rerun):
    spec, out, lines = base
    copy = tmp_path / "out"
    shutil.copytree(out, copy)
    if text is None:
        text = lines[0].replace(b'"', b"") + b"".join(lines[1:])
    (copy / "summary.csv").write_bytes(text)
    r = resume(spec, copy)
    assert f"{RUNS - rerun} already" in r.stdout and "repaired" not in r.stderr
    assert (copy / "summary.csv").read_bytes().splitlines(keepends=True)[0] == lines[0]
    with open(copy / "summary.csv", newline="") as f:
        assert len({x["run_id"] for x in csv.DictReader(f)}) == RUNS


def test_a_cell_with_a_line_break_or_a_nul_is_written_on_one_line(tmp_path):
    spec = tiny_spec(tmp_path / "breaks.toml", 'two\r\nlines, "quoted"\u0000', values=[0.1])
    out = tmp_path / "out"
    resume(spec, out)
    lines = (out / "summary.csv").read_bytes().splitlines()
    assert len(lines) == HEADER_LINES + 3 and b'"two  lines, ""quoted"" ",' in lines[1]
    # and a resume reads it back as this run's row: nothing is damaged, nothing runs again
    again = resume(spec, out)
    assert "repaired" not in again.stderr and "3 already" in again.stdout


def crlf(data: bytes) -> bytes:
    return data.replace(b"\n", b"\r\n")


def bom(data: bytes) -> bytes:
    return b"\xef\xbb\xbf" + data


def unquoted_header(data: bytes) -> bytes:
    head, rest = data.split(b"\n", 1)
    return head.replace(b'"', b"") + b"\n" + rest


SAVED_BY_A_SPREADSHEET = {"crlf": crlf, "bom": bom, "crlf+bom": lambda d: bom(crlf(d)),
                          "crlf+bom+unquoted": lambda d: bom(crlf(unquoted_header(d)))}


@pytest.mark.parametrize("save", SAVED_BY_A_SPREADSHEET.values(), ids=SAVED_BY_A_SPREADSHEET.keys())
def test_a_store_saved_with_crlf_or_a_bom_is_read_as_the_same_rows(base, tmp_path, save):
    spec, out, lines = base
    copy = tmp_path / "out"
    shutil.copytree(out, copy)
    summary, plan = b"".join(lines), (out / "runs.csv").read_bytes()
    (copy / "summary.csv").write_bytes(save(summary))
    (copy / "runs.csv").write_bytes(save(plan))
    r = resume(spec, copy)
    assert f"{RUNS} already" in r.stdout and "0 ok and 0 failed now, 0 missing" in r.stdout
    assert "repaired" not in r.stderr and "restored" not in r.stderr, r.stderr
    assert not (copy / "summary.damaged.csv").exists()
    # summary.csv is rewritten as the sweep writes it (rows are appended to it); runs.csv is left alone
    assert (copy / "summary.csv").read_bytes() == summary
    assert (copy / "runs.csv").read_bytes() == save(plan)


@pytest.mark.parametrize("lose", [("runs.csv",), ("spec.toml",), ("runs.csv", "spec.toml")])
def test_a_resume_restores_a_missing_plan_and_spec_copy(base, tmp_path, lose):
    spec, out, _ = base
    copy = tmp_path / "out"
    shutil.copytree(out, copy)
    for name in lose:
        (copy / name).unlink()
    r = resume(spec, copy)
    assert f"{RUNS} already" in r.stdout
    note = [line for line in r.stderr.splitlines() if "restored" in line]
    assert note == [f"cosim sweep: restored {' and '.join(f'{n} (missing)' for n in reversed(lose))} in {copy}"]
    for name in ("runs.csv", "spec.toml", "summary.csv"):
        assert (copy / name).read_bytes() == (out / name).read_bytes(), name


def test_a_plan_holding_other_rows_is_rewritten(base, tmp_path):
    spec, out, _ = base
    copy = tmp_path / "out"
    shutil.copytree(out, copy)
    (copy / "runs.csv").write_bytes((out / "runs.csv").read_bytes().replace(b"0.11", b"0.12"))
    r = resume(spec, copy)
    assert f"cosim sweep: restored runs.csv (not the plan's rows) in {copy}" in r.stderr
    assert (copy / "runs.csv").read_bytes() == (out / "runs.csv").read_bytes()


def test_the_advice_on_a_changed_spec_works_as_printed_with_a_relative_base(tmp_path):
    """The refusal says "resume with the original (copied to OUT/spec.toml)": that copy resumes the sweep,
    though its base was relative to the spec's own folder, not to OUT."""
    import os

    (tmp_path / "specs").mkdir()

    def relative_spec(name, values):
        spec = tiny_spec(tmp_path / "specs" / name, "bl", values=values)
        relative = os.path.relpath(PAPER, spec.parent)
        spec.write_text(spec.read_text().replace(f'base = "{PAPER}"', f'base = "{relative}"'))
        assert f'base = "{relative}"' in spec.read_text()
        return spec

    out = tmp_path / "runs" / "rel"   # another depth than the spec's: OUT/<base> is no file
    resume(relative_spec("rel.toml", [0.1]), out)
    changed = relative_spec("changed.toml", [0.11])
    refused = resume(changed, out, status=2)
    assert f"Resume with the original (copied to {out / 'spec.toml'})" in refused.stderr
    again = resume(out / "spec.toml", out)
    assert "3 already" in again.stdout and "0 missing" in again.stdout


def test_a_store_written_before_the_worker_fingerprint_column_resumes_with_nothing_run_again(base, tmp_path):
    spec, out, lines = base
    copy = tmp_path / "out"
    shutil.copytree(out, copy)
    header = next(csv.reader([lines[0].decode()]))
    at = header.index("worker_fingerprint")
    records = [next(csv.reader([line.decode()])) for line in lines]
    assert len({r[at] for r in records[1:]}) == 1 and len(records[1][at]) == 64  # the local pool's workers record it
    old = [[c for i, c in enumerate(r) if i != at] for r in records]  # as a store of 0.1.0 before it was written
    with open(copy / "summary.csv", "w", newline="") as f:  # as the sweep wrote it: the header quoted, minimal quoting
        f.write('"' + '","'.join(old[0]) + '"\n')
        csv.writer(f, lineterminator="\n").writerows(old[1:])
    r = resume(spec, copy)
    assert f"{RUNS} already" in r.stdout and "0 missing" in r.stdout and "repaired" not in r.stderr, r.stderr
    got = {x["run_id"]: x for x in rows(copy)}
    assert list(got[records[1][0]])[at] == "worker_fingerprint" and {x["worker_fingerprint"] for x in got.values()} == {""}
    assert {k: {c: v for c, v in x.items() if c != "worker_fingerprint"} for k, x in got.items()} == \
        {x["run_id"]: {c: v for c, v in x.items() if c != "worker_fingerprint"} for x in rows(out)}
