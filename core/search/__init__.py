"""Red teaming that searches (``roboart search``): a :class:`ProgramSpace` of edit-program
parameters, and a :class:`Search` that proposes factors near the worst-predicted ones, round after
round, predicting each through the pipeline into one run store (``space.py``, ``loop.py``)."""
from .loop import SEARCH_FILE, Node, Search, SearchSettings, proposal_name, read_search
from .space import KIND_ORDER, ProgramSpace, Proposal, SearchError, key

__all__ = ["KIND_ORDER", "Node", "ProgramSpace", "Proposal", "SEARCH_FILE", "Search", "SearchError",
           "SearchSettings", "key", "proposal_name", "read_search"]
