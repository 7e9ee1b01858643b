"""Critics (paper section 4.1, appendix B): keep the best candidate edit or reject them all.

* ``heuristic``: offline default, measured checks per op of the factor's program;
* ``openai-compatible``: a chat VLM over HTTP (OpenAI, or a local vLLM / Ollama via ``base_url``);
* ``gemini``: Gemini over its REST API;
* ``transformers``: a local VLM (LLaVA / Idefics3 family) from a weights directory.
"""
from .base import CRITICS, Critic, Decision

CRITICS.register("heuristic", "roboart.core.critics.heuristic:HeuristicCritic")
CRITICS.register("openai-compatible", "roboart.core.critics.openai_compatible:OpenAICompatibleCritic")
CRITICS.register("gemini", "roboart.core.critics.gemini_critic:GeminiCritic")
CRITICS.register("transformers", "roboart.core.critics.transformers_critic:TransformersCritic")

__all__ = ["CRITICS", "Critic", "Decision"]
