"""Critics: keep the best candidate edit or reject them all (paper section 4.1, appendix B)."""
from .base import CRITICS, Critic, Decision

__all__ = ["CRITICS", "Critic", "Decision"]
