"""fmu_kit/ is the FMU machinery below both FMUs: it knows no model, and the controller FMU needs nothing of the plant's build."""
import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MODELS = {"plant_fmu", "controller", "controller_fmu", "loop_fmu", "cosim"}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    names = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    return names | {n.module.split(".")[0] for n in ast.walk(tree)
                    if isinstance(n, ast.ImportFrom) and n.module and not n.level}


def test_fmu_kit_imports_no_model_and_nothing_above_it():
    files = sorted((ROOT / "fmu_kit").rglob("*.py"))
    assert len(files) >= 8
    assert {str(f.relative_to(ROOT)): _imports(f) & MODELS for f in files if _imports(f) & MODELS} == {}


def test_the_generic_model_description_step_takes_the_model_s_units_with_no_fallback():
    from fmu_kit.build import complete_model_description

    xml = b"<fmiModelDescription><CoSimulation/><ModelVariables/><ModelStructure/></fmiModelDescription>"
    with pytest.raises(TypeError):  # no units, unit_of, initial_dependencies: no plant's by default
        complete_model_description(xml, "")
    done = complete_model_description(xml, "", {"s": {"s": 1}}, lambda name: "", lambda name: [])
    assert b'<Unit name="s">' in done and b'name="m"' not in done


def test_the_controller_fmu_s_cache_key_hashes_no_file_of_the_plant_s_build(monkeypatch):
    from controller_fmu import build

    read = []
    original = Path.read_bytes
    monkeypatch.setattr(Path, "read_bytes", lambda self: read.append(self.resolve()) or original(self))
    build.source_digest(3)
    plant = {p.resolve() for p in (ROOT / "plant_fmu").glob("*.py")} - {
        (ROOT / "plant_fmu" / n).resolve() for n in ("__init__.py", "cable_model.py", "cable_core.py")}
    assert read and not set(read) & plant, sorted(set(read) & plant)


def test_an_fmu_build_works_in_a_python_host_that_has_run_one_of_our_fmus(fmu3, tmp_path):
    """pythonfmu's wrapper puts a running FMU's resources/ first on sys.path, and its copy of
    pythonfmu (no builder) then stands for the package: a notebook that ran our FMU in fmpy and
    then builds one stopped with "No module named 'pythonfmu.builder'". The build gives the same
    bytes as in a fresh process, and leaves the host's modules as they were."""
    script = f"""
import sys, fmpy
fmpy.simulate_fmu({str(fmu3)!r}, stop_time=0.01)
before = sys.modules["pythonfmu"]
assert "resources" in before.__file__, before.__file__  # the situation this test is about
from plant_fmu.build import build_fmu
build_fmu({str(tmp_path / "after")!r}, 2, cross_check=False, light=True)
assert sys.modules["pythonfmu"] is before
"""
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=tmp_path)
    assert run.returncode == 0, run.stderr[-2000:]
    fresh = subprocess.run([sys.executable, "-c", "from plant_fmu.build import build_fmu; "
                            f"build_fmu({str(tmp_path / 'fresh')!r}, 2, cross_check=False, light=True)"],
                           capture_output=True, text=True, cwd=tmp_path)
    assert fresh.returncode == 0, fresh.stderr[-2000:]
    assert (tmp_path / "after" / "CableFmu.fmu").read_bytes() == (tmp_path / "fresh" / "CableFmu.fmu").read_bytes()
