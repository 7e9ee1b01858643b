"""``roboart edit``: try one factor (or a typed prompt) on one image, the quickest way to see an edit.

Writes ``DIR/candidate_<i>.png`` and ``DIR/decision.json`` (``{"accepted", "best", "reasoning",
"source", "factor", "candidates"}``). Backend constructor options go through ``--editor-opt`` /
``--critic-opt KEY=VALUE`` (values parsed as JSON when they parse, e.g. ``weights=/models/ip2p``).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from . import COMMON


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("edit", parents=[COMMON], help="edit one image with one factor and let the critic choose",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--factor", help="factor name in the library (e.g. light_red, mat_blue, candle)")
    what.add_argument("--prompt", help="free-form edit prompt, e.g. 'yellow light' or 'add a red cup'")
    p.add_argument("--image", required=True, type=Path, help="input RGB image (PNG/JPEG)")
    p.add_argument("--camera", default="overhead", help="camera the image comes from (overhead | wrist)")
    p.add_argument("--n", type=int, default=4, help="candidates to generate (paper: 4)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--editor", default="procedural", help="editor backend (procedural, diffusers, gemini, openai)")
    p.add_argument("--critic", default="heuristic",
                   help="critic backend (heuristic, openai-compatible, gemini, transformers; 'none' skips)")
    p.add_argument("--editor-opt", action="append", default=[], metavar="KEY=VALUE", help="editor constructor option")
    p.add_argument("--critic-opt", action="append", default=[], metavar="KEY=VALUE", help="critic constructor option")
    p.add_argument("--translator-opt", action="append", default=[], metavar="KEY=VALUE",
                   help="read --prompt with a chat LLM instead of the offline parser: model=..., base_url=..., "
                        "api_key_env=... (core/programs/translate.py; the [api] extra)")
    p.add_argument("--library", type=Path, help="factor library TOML (default: the paper's twelve factors)")
    p.add_argument("--keypoint", help="target keypoint 'U,V' in this image's pixels (kept visible)")
    p.add_argument("--out", required=True, type=Path, help="output directory")
    p.set_defaults(func=run)


def _options(pairs: list[str], flag: str) -> dict[str, Any]:
    from roboart.core.errors import RoboartError
    opts: dict[str, Any] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise RoboartError(f"{flag} {pair!r}: expected KEY=VALUE")
        try:
            opts[key.replace("-", "_")] = json.loads(value)
        except json.JSONDecodeError:
            opts[key.replace("-", "_")] = value
    return opts


def _create(registry, name: str, opts: dict[str, Any], flag: str):
    """registry.create with a one-line error for an option the backend does not take."""
    from roboart.core.errors import RoboartError
    cls = registry.get(name)
    try:
        return cls(**opts)
    except TypeError as exc:
        raise RoboartError(f"{flag}: {registry.kind} {name!r} does not take these options ({exc})") from None


def _keypoint(text: str | None) -> tuple[float, float] | None:
    from roboart.core.errors import RoboartError
    if text is None:
        return None
    try:
        u, v = (float(t) for t in text.split(","))
    except ValueError:
        raise RoboartError(f"--keypoint {text!r}: expected U,V (two numbers, e.g. 48,60)") from None
    return u, v


def _load_image(path: Path):
    from roboart.core.errors import RoboartError
    from roboart.core.png import ImageDecodeError, decode_image
    if not path.is_file():
        raise RoboartError(f"{path}: image file not found")
    try:
        return decode_image(path)
    except ImageDecodeError as exc:
        raise RoboartError(f"{path}: cannot read the image ({exc})") from None


def run(args: argparse.Namespace) -> int:
    from roboart.core.critics import CRITICS
    from roboart.core.editors import EDITORS
    from roboart.core.errors import RoboartError
    from roboart.core.factors import FactorLibrary
    from roboart.core.observations import Instruction, save_png
    from roboart.core.secrets import redact

    if args.n < 1:
        raise RoboartError(f"--n must be at least 1, got {args.n}")
    image = _load_image(args.image)
    keypoint = _keypoint(args.keypoint)
    understood = None
    if args.prompt is not None:
        from roboart.core.editors.prompt_parser import interpret_prompt
        translator = None
        if args.translator_opt:
            from roboart.core.programs.translate import LLMTranslator
            opts = _options(args.translator_opt, "--translator-opt")
            try:
                translator = LLMTranslator(**opts)
            except TypeError as exc:
                raise RoboartError(f"--translator-opt: {exc}") from None
        factor, understood = interpret_prompt(args.prompt, cameras=(args.camera,), translator=translator)
        if not args.quiet:
            print(understood)
    else:
        library = FactorLibrary.load(args.library)
        factor = library[args.factor]
        if args.camera not in factor.prompts:
            raise RoboartError(f"--camera {args.camera!r}: the library's cameras are {', '.join(library.cameras)}")
    editor = _create(EDITORS, args.editor, _options(args.editor_opt, "--editor-opt"), "--editor-opt")
    instruction = Instruction(camera=args.camera, keypoint=keypoint) if keypoint else None
    candidates = editor.edit(image, factor, args.camera, args.n, args.seed, instruction)
    args.out.mkdir(parents=True, exist_ok=True)
    paths = []
    for i, cand in enumerate(candidates):
        path = args.out / f"candidate_{i}.png"
        save_png(cand.image, path)
        paths.append(path)
    if args.critic == "none":
        decision = {"accepted": None, "best": None, "reasoning": "no critic (--critic none)", "source": "none"}
    else:
        critic = _create(CRITICS, args.critic, _options(args.critic_opt, "--critic-opt"), "--critic-opt")
        context = {"factor": factor, "camera": args.camera, "keypoint": keypoint}
        decision = critic.judge(image, [c.image for c in candidates], factor.instruction, context).to_json()
    program = factor.program
    record = {**decision, "factor": factor.to_json(), "understood": understood,
              "program": program.to_json(), "program_text": program.describe(), "editor": editor.config(),
              "candidates": [{"file": p.name, "params": c.params} for p, c in zip(paths, candidates)]}
    (args.out / "decision.json").write_text(redact(json.dumps(record, indent=1, default=str)) + "\n")
    if not args.quiet:
        if decision["accepted"]:
            print(f"accepted: best candidate {decision['best']} -> {paths[decision['best']]}")
        elif decision["accepted"] is None:
            print(f"wrote {len(paths)} candidates to {args.out}")
        else:
            print(f"rejected all {len(paths)} candidates ({decision['source']}); see {args.out / 'decision.json'}")
    return 0
