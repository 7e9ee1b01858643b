"""``roboart experiment``: the paper's section 5 reproduced in the sim cell.

Steps (each resumable, see ``runner``): 1 truth (rollouts), 2-3 predictions through the core
pipeline and the table-2 analog, 4 the detector on real first frames (section 5.3), 5 the
appendix-D ablation, 6 targeted data collection and co-fine-tuning (section 5.2), 7 the report.

    from roboart.sim.experiment import make_config, run_experiment
    cfg = make_config("tiny", "out/", policies={"hybrid": "ck_h", "diffusion": "ck_d"},
                      nominal="S_nom", val="S_val")
    summary = run_experiment(cfg, command="...")
"""
from .config import PRESETS, STEPS, ExperimentConfig, ExperimentError, PolicySpec, make_config
from .runner import run_experiment

__all__ = ["PRESETS", "STEPS", "ExperimentConfig", "ExperimentError", "PolicySpec", "make_config",
           "run_experiment"]
