"""dr_core's packages stand on floors, and a module imports only from its own floor or below
(counting imports inside functions). The floors are the architecture a newcomer reads; a new
package gets a floor here, and an import that climbs one fails with the edge that climbs.

The engine never imports the dashboard (``ui``) or gradio: a front end sits above it."""

from __future__ import annotations

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("_cycles", ROOT / "tests" / "test_import_cycles.py")
_cycles = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_cycles)  # type: ignore[union-attr]

# Lowest first. Packages of one floor may import each other (the records, the codec and the
# config share one floor: a library's metadata holds its codec, the codec its config). The
# paper's steps (decompose, retrieve, recompose) are folders whose parts stand on different
# floors, so a part with its own floor is named "step.part"; the step's other modules stand on
# the step's floor.
STEPS = ("decompose", "retrieve", "recompose")
FLOORS: tuple[tuple[str, ...], ...] = (
    ("dr_core", "exceptions", "tomlio", "action_text", "decompose", "decompose.keyframes",
     "decompose.skills", "recompose", "perception", "viz"),
    ("actions", "config", "data"),
    ("llm", "retrieve", "recompose.prompting", "decompose.annotation", "envs",
     "decompose.importers"),
    ("retrieve.planner", "recompose.predictors", "decompose.build", "rollout", "robots", "training",
     "run_config"),
    ("workspace", "methods"),
    ("evaluation", "workbench", "cli", "__main__"),
)  # fmt: skip


def _package(module: str) -> str:
    parts = module.split(".")
    if len(parts) > 2 and parts[1] in STEPS:
        part = f"{parts[1]}.{parts[2]}"
        return part if part in _floor_of() else parts[1]
    return parts[1] if len(parts) > 1 else parts[0]


def _floor_of() -> dict[str, int]:
    return {p: k for k, floor in enumerate(FLOORS) for p in floor}


def test_every_package_has_a_floor():
    floors = _floor_of()
    packages = {_package(m) for m in _cycles._modules()}
    missing = sorted(packages - set(floors))
    assert not missing, f"packages with no floor in tests/test_layers.py FLOORS: {missing}"
    gone = sorted(set(floors) - packages)
    assert not gone, f"FLOORS names packages that do not exist: {gone}"


def test_no_module_imports_from_a_floor_above_it():
    floors = _floor_of()
    modules = _cycles._modules()
    climbs = []
    for name, path in modules.items():
        for dep in _cycles._imports(name, path, modules):
            a, b = _package(name), _package(dep)
            if floors.get(b, -1) > floors.get(a, -1):
                climbs.append(f"{name} (floor {floors[a]}) imports {dep} (floor {floors[b]})")
    assert not climbs, "imports that climb a floor:\n" + "\n".join(sorted(climbs))


def test_the_engine_never_imports_the_dashboard():
    offenders = []
    for path in sorted((ROOT / "dr_core").rglob("*.py")):
        for k, line in enumerate(path.read_text().splitlines(), 1):
            words = line.strip().split()
            if words[:1] in (["import"], ["from"]) and len(words) > 1:
                top = words[1].split(".")[0]
                if top in ("ui", "gradio", "app"):
                    offenders.append(f"{path.relative_to(ROOT)}:{k}: {line.strip()}")
    assert not offenders, "dr_core imports a front end:\n" + "\n".join(offenders)
