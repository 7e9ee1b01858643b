"""The dashboard tests' helpers (dash_synthetic.py) import from this folder; the synthetic run
fixtures themselves live in tests/conftest.py, shared with the CLI tests and the probes."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
