"""fmu_kit/ is the FMU machinery below both FMUs: it knows no model, and the controller FMU needs nothing of the plant's build."""
import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MODELS = {"plant_fmu", "controller", "controller_fmu", "cosim"}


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
