"""roboart.core: the predictive red-teaming method (RoboART, Algorithm 1)."""
