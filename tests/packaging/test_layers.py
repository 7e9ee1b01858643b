"""The layers point one way: the method (core/) imports none of its front ends, and backends and
commands come in through entry points, the way a separately installed package adds its own."""
import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
FRONT_ENDS = ("roboart.sim", "roboart.dashboard", "roboart.layouts", "roboart.cli")


def _imports(path: Path):
    tree = ast.parse(path.read_text(), filename=str(path))
    package = "roboart." + ".".join(path.relative_to(ROOT).with_suffix("").parts[:-1])
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against the module's package
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                yield ".".join(base + ([node.module] if node.module else []))
            else:
                yield node.module or ""


def _violations(folder: str, forbidden: tuple[str, ...]) -> list[str]:
    return [f"{p.relative_to(ROOT)}: {name}" for p in sorted((ROOT / folder).rglob("*.py"))
            for name in _imports(p) if name in forbidden or name.startswith(tuple(f + "." for f in forbidden))]


def test_core_imports_no_front_end():
    assert not _violations("core", FRONT_ENDS)


# the same rules as pyproject's [tool.importlinter] contracts (tests/packaging/test_static_tools.py runs
# import-linter itself), read here from the source alone: no install needed, so it runs everywhere
@pytest.mark.parametrize("folder, forbidden", [
    ("layouts", ("roboart.cli", "roboart.dashboard", "roboart.sim")),  # pure blueprints: core only
    ("dashboard", ("roboart.cli", "roboart.sim")),
    ("sim", ("roboart.cli", "roboart.dashboard")),
    ("cli", ("roboart.sim",)),  # sim's commands come in by the roboart.commands entry point
])
def test_front_ends_import_no_cli_and_no_sideways_front_end(folder, forbidden):
    assert not _violations(folder, forbidden)


def test_the_sim_commands_come_in_by_entry_point():
    from roboart.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    assert {"sim", "experiment", "embed", "train"} <= set(sub.choices)
    assert sub.choices["sim"].prog == "roboart sim"


class _EntryPoint:
    def __init__(self, name, value):
        self.name, self.value = name, value

    def load(self):
        import importlib

        module, _, attr = self.value.partition(":")
        obj = importlib.import_module(module)
        for part in filter(None, attr.split(".")):
            obj = getattr(obj, part)
        return obj


def test_a_backend_registered_by_entry_point_is_found_by_name(monkeypatch):
    import importlib.metadata as md

    from roboart.core.registry import Registry

    def entry_points(group):
        return [_EntryPoint("mine", "roboart.core.editors.procedural:ProceduralEditor")] if group == "roboart.editors" else []

    monkeypatch.setattr(md, "entry_points", entry_points)
    reg = Registry("editor")
    reg.register("builtin", "roboart.core.editors.procedural:ProceduralEditor")
    assert reg.names() == ["builtin", "mine"]
    from roboart.core.editors.procedural import ProceduralEditor

    assert reg.get("mine") is ProceduralEditor


def test_the_sample_policy_embedder_comes_in_by_entry_point():
    from roboart.core.embedders import EMBEDDERS

    assert "policy" in EMBEDDERS.names()  # declared in pyproject.toml, not registered by core
    assert EMBEDDERS.get("policy").__module__.startswith("roboart.sim.")


def test_a_plugin_scorer_is_a_valid_score_name(monkeypatch):
    import importlib.metadata as md

    from roboart.core import scoring

    monkeypatch.setattr(md, "entry_points", lambda group: [_EntryPoint("knn-cosine-k1", "roboart.core.scoring:KNNScorer")]
                        if group == "roboart.scorers" else [])
    monkeypatch.setattr(scoring, "SCORERS", scoring.Registry("scorer"))
    assert "knn-cosine-k1" in scoring.score_names()
    assert isinstance(scoring.make_scorer("knn-cosine-k1", k=1), scoring.KNNScorer)
    with pytest.raises(scoring.ScoringError, match="knn-cosine-k1"):
        scoring.make_scorer("nope", k=1)


def test_a_plugin_command_group_is_added_to_the_cli(monkeypatch, tmp_path, capsys):
    import importlib.metadata as md
    import sys

    (tmp_path / "roboart_plugin_cmd.py").write_text(
        "def register(sub):\n"
        "    p = sub.add_parser('hello', help='a plugin command')\n"
        "    p.set_defaults(func=lambda args: print('hello from a plugin') or 0)\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(md, "entry_points", lambda group: [_EntryPoint("hello", "roboart_plugin_cmd")]
                        if group == "roboart.commands" else [])
    from roboart.cli import main

    assert main(["hello"]) == 0 and "hello from a plugin" in capsys.readouterr().out
    sys.modules.pop("roboart_plugin_cmd", None)


def test_a_built_in_command_builds_only_its_own_parser_and_help_lists_all():
    import subprocess
    import sys

    from roboart.cli import COMMANDS, build_parser

    sub = next(a for a in build_parser(["--debug", "run", "x.toml"])._actions if a.dest == "command")
    assert set(sub.choices) == {"run", "rescore"}
    every = next(a for a in build_parser()._actions if a.dest == "command")
    assert {n for names in COMMANDS.values() for n in names} | {"sim"} <= set(every.choices)
    for argv in (["sim", "--help"], ["nosuch"], []):  # a plugin's command, a typo, help: the full parser
        sub = next(a for a in build_parser(argv)._actions if a.dest == "command")
        assert set(sub.choices) == set(every.choices)
    # and each module's names are what it registers
    code = ("import argparse, importlib, json; from roboart.cli import COMMANDS\n"
            "out = {}\n"
            "for m in COMMANDS:\n"
            "    s = argparse.ArgumentParser().add_subparsers(); importlib.import_module(m).register(s)\n"
            "    out[m] = sorted(s.choices)\n"
            "print(json.dumps(out))")
    import json

    got = json.loads(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout)
    assert got == {m: sorted(names) for m, names in COMMANDS.items()}
