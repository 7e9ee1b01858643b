"""Image editors: nominal image + factor prompt -> n edited candidates (paper section 4.1)."""
from .base import EDITORS, Candidate, Editor

__all__ = ["EDITORS", "Candidate", "Editor"]
