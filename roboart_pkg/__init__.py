"""roboart: predictive red teaming of robot visuomotor policies."""

__version__ = "0.1.0"
