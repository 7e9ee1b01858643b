"""The optional LLM translator: the op schema goes to the model, its JSON is validated like typed input."""
import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from http_fakes import FakeServer, json_reply  # noqa: E402

pytest.importorskip("httpx")

from roboart.core.editors.prompt_parser import PromptError, interpret_prompt  # noqa: E402
from roboart.core.programs.translate import LLMTranslator, op_schema, parse_reply  # noqa: E402


def chat(text):
    return json_reply({"choices": [{"message": {"content": text}}]})


def test_the_model_gets_the_schema_and_its_program_is_used():
    reply = '```json\n{"ops": [{"op": "camera", "haze": 0.5}, {"op": "add_object", "target_object": "ball", "count": 2}]}\n```'
    with FakeServer([chat(reply)]) as srv:
        t = LLMTranslator(model="m", base_url=srv.url)
        factor, line = interpret_prompt("a spooky fog and two balls", translator=t)
        body = json.loads(srv.requests[0]["body"])
    assert line.startswith("understood as: camera(haze 0.5) + add_object(ball, count 2)")
    assert "translated by" in line and factor.identity["params"]["ops"][0] == {"op": "camera", "haze": 0.5}
    system = body["messages"][0]["content"]
    assert '"relight"' in system and '"intensity"' in system and body["messages"][1]["content"] == "a spooky fog and two balls"
    assert "Authorization" not in srv.requests[0]["headers"]  # no key goes to a server it was not meant for


@pytest.mark.parametrize("reply, message", [
    ("sure, here you go", "holds no JSON object"),
    ('{"ops": [{"op": "teleport"}]}', "unknown op 'teleport'"),
    ('{"ops": [{"op": "relight", "intensity": 40}]}', "field 'intensity' must be in"),
    ('{"ops": []}', "non-empty list"),
])
def test_an_invalid_program_is_one_line(reply, message):
    with pytest.raises(PromptError) as info:
        parse_reply(reply)
    assert message in str(info.value) and "\n" not in str(info.value)


def test_schema_lists_every_op_with_its_fields():
    s = op_schema()
    assert {"relight", "resurface", "add_object", "add_person", "geometry", "camera"} <= set(s)
    assert "count" in s["add_object"]["fields"] and s["geometry"]["fields"]["zoom"] == 1.0


def test_roboart_edit_with_a_translator(tmp_path):
    from roboart.cli import main
    from roboart.core.observations import save_png
    from http_fakes import scene
    img, _ = scene()
    save_png(img, tmp_path / "in.png")
    with FakeServer([chat('{"ops": [{"op": "relight", "intensity": 0.4}]}')]) as srv:
        rc = main(["edit", "--prompt", "night time", "--image", str(tmp_path / "in.png"), "--out", str(tmp_path / "o"),
                   "--n", "2", "--quiet", "--translator-opt", f"base_url={srv.url}", "--translator-opt", "model=m"])
    assert rc == 0
    d = json.loads((tmp_path / "o" / "decision.json").read_text())
    assert d["program"] == [{"op": "relight", "intensity": 0.4}] and d["accepted"]
