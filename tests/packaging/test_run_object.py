"""Front ends open one ``roboart.core.run.Run``; only core wires the stages (issue #25, item 3).

Read from the source alone (an AST walk, no install needed): outside core/ nothing constructs a
``Pipeline`` (the mixin class the Run replaced) or a stage object, and no front end imports the
module that held it; inside core/, the stages are composed, not mixed in (no stage class inherits
from another).
"""
import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
OUTSIDE_CORE = ("cli", "dashboard", "layouts", "sim", "benchmarks", "scripts", "tests")
FRONT_ENDS = ("cli", "dashboard", "layouts", "sim")
# what only core's Run makes: the class it replaced, the stages and their shared context
CORE_ONLY = {"Pipeline", "RunContext", "SetsStage", "EditStage", "FusedEditStage", "AssembleStage", "EmbedStage",
             "ScoreStage", "EstimateStage", "OutputStage"}


def _modules(folders):
    for folder in folders:
        for path in sorted((ROOT / folder).rglob("*.py")):
            yield path, ast.parse(path.read_text(encoding="utf-8"), filename=str(path))


def _called_name(call: ast.Call) -> str | None:
    f = call.func
    return f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else None


def test_nothing_outside_core_constructs_a_pipeline_or_a_stage():
    found = [f"{path.relative_to(ROOT)}:{node.lineno}: {_called_name(node)}(...)"
             for path, tree in _modules(OUTSIDE_CORE) for node in ast.walk(tree)
             if isinstance(node, ast.Call) and _called_name(node) in CORE_ONLY]
    assert not found, "open a roboart.core.run.Run instead: " + "; ".join(found)


def test_no_front_end_imports_the_old_pipeline_module():
    found = [f"{path.relative_to(ROOT)}:{node.lineno}" for path, tree in _modules(FRONT_ENDS)
             for node in ast.walk(tree)
             if (isinstance(node, ast.ImportFrom) and node.module == "roboart.core.pipeline")
             or (isinstance(node, ast.Import) and any(a.name == "roboart.core.pipeline" for a in node.names))]
    assert not found and not (ROOT / "core" / "pipeline.py").exists()


def test_the_front_ends_open_a_run():
    opened = {path.relative_to(ROOT).as_posix() for path, tree in _modules(FRONT_ENDS + ("benchmarks",))
              for node in ast.walk(tree)
              if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "open"
              and isinstance(node.func.value, ast.Name) and node.func.value.id == "Run"}
    assert opened >= {"dashboard/model.py", "dashboard/snapshot.py", "cli/commands/search.py",
                      "cli/commands/dashboard.py", "cli/commands/run.py", "sim/experiment/predictions.py",
                      "sim/experiment/search_check.py", "benchmarks/bench_remote.py"}


def test_the_stages_are_composed_not_mixed_in():
    stages = ROOT / "core" / "stages"
    mixed = [f"{path.name}: class {node.name}({', '.join(ast.unparse(b) for b in node.bases)})"
             for path in sorted(stages.glob("*.py"))
             for node in ast.walk(ast.parse(path.read_text(encoding="utf-8")))
             if isinstance(node, ast.ClassDef) and node.name in CORE_ONLY and node.bases]
    run = ast.parse((ROOT / "core" / "run.py").read_text(encoding="utf-8"))
    (cls,) = [n for n in run.body if isinstance(n, ast.ClassDef) and n.name == "Run"]
    assert not mixed and not cls.bases


def test_each_stage_module_states_its_inputs_and_outputs():
    stages = ROOT / "core" / "stages"
    names = ("context", "preflight", "sets", "edit", "fused", "assemble", "embed", "score", "estimate", "report",
             "calls")
    docs = {n: ast.get_docstring(ast.parse((stages / f"{n}.py").read_text(encoding="utf-8"))) or "" for n in names}
    silent = [n for n, doc in docs.items() if "Inputs:" not in doc or "Output" not in doc]
    assert not silent, f"core/stages modules whose docstring does not state their inputs and outputs: {silent}"
