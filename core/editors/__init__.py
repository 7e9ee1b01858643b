"""Image editors (paper section 4.1): nominal image + factor -> n candidate edits.

Backends register by dotted path so that listing them imports nothing heavy:

* ``procedural``: offline default, no weights (every factor from its edit program);
* ``diffusers``: local InstructPix2Pix / inpainting / FLUX.1 Kontext / Qwen-Image-Edit pipelines;
* ``gemini`` and ``openai``: cloud image editing over HTTP (keys from the environment).
"""
from .base import EDITORS, Candidate, Editor

EDITORS.register("procedural", "roboart.core.editors.procedural:ProceduralEditor")
EDITORS.register("diffusers", "roboart.core.editors.diffusers_editor:DiffusersEditor")
EDITORS.register("gemini", "roboart.core.editors.gemini_editor:GeminiEditor")
EDITORS.register("openai", "roboart.core.editors.openai_editor:OpenAIEditor")

__all__ = ["EDITORS", "Candidate", "Editor"]
