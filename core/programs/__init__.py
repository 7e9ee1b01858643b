"""Edit programs: an edit is an ordered list of ops (relight, resurface, add_object, add_person,
geometry, camera), each applied by the offline editor and checked by the offline critic.

A factor is its program (``Factor.program``); ``parser.parse_program(text)`` reads a typed
prompt into one; ``Program.from_json`` validates one written by hand or by an LLM translator.
"""
from .base import OPS, Check, EditContext, JudgeContext, Op, Program, ProgramError

OPS.register("relight", "roboart.core.programs.relight:Relight")
OPS.register("resurface", "roboart.core.programs.resurface:Resurface")
OPS.register("add_object", "roboart.core.programs.objects:AddObject")
OPS.register("add_person", "roboart.core.programs.objects:AddPerson")
OPS.register("geometry", "roboart.core.programs.geometry:Geometry")
OPS.register("camera", "roboart.core.programs.camera:Camera")


__all__ = ["OPS", "Check", "EditContext", "JudgeContext", "Op", "Program", "ProgramError"]
