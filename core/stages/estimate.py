"""Estimate: a preliminary prediction of a factor from its first batch of kept edits.

A run edits a factor's first ``first_batch`` observations, then (while the rest is edited) predicts
the factor from the edits kept so far, per policy whose S_nom and S_val are embedded already: those
edits are embedded in memory (never stored, so the final embeddings, hence predictions, are those
of a run without it), scored against S_nom with the detector the final prediction builds, and the
entry, marked ``"preliminary": true``, is stored as the policy's latest predictions (the ranking
with it) until the final prediction replaces it.

Inputs: the run context (store, embedders, settings), the sets stage (the edit set), the assemble
stage (the factor's kept edits among the batch), the embed stage (S_nom's and S_val's keys), the
score stage (the detector) and the output stage (predictions.json). Outputs: {policy: the
factor's preliminary entry}, stored as above and passed to ``on_estimate``.
"""
from __future__ import annotations

from typing import Any, Callable, Mapping, Sequence

import numpy as np

from ..factors import Factor
from . import ProgressCallback
from .assemble import AssembleStage
from .context import RunContext
from .embed import EmbedStage
from .report import OutputStage
from .score import ScoreStage
from .sets import SetsStage


class EstimateStage:
    """Preliminary predictions (module docstring). ``on_estimate``: called with (policy, factor,
    its preliminary entry) for each one."""

    def __init__(self, ctx: RunContext, sets: SetsStage, assembly: AssembleStage, embeds: EmbedStage,
                 scores: ScoreStage, outputs: OutputStage,
                 on_estimate: Callable[[str, str, dict], None] | None = None) -> None:
        self.ctx, self.config, self.store, self.stats = ctx, ctx.config, ctx.store, ctx.stats
        self.sets, self.assembly, self.embeds, self.scores, self.outputs = sets, assembly, embeds, scores, outputs
        self.on_estimate = on_estimate
        self._estimators: dict[str, Any] = {}  # policy -> Detector fitted for preliminary estimates

    def estimator(self, policy: str, latest: Mapping[str, Any] | None) -> Any:
        """The Detector fitted on S_nom with tau from S_val for preliminary estimates (None: a
        base set is not embedded yet, or nothing was predicted to take R_nom from): the one the final
        prediction builds (``detector_for``), with the R_nom of the latest predictions."""
        det = self._estimators.get(policy)
        if det is not None:
            return det
        nom = self.store.find_embeddings(self.embeds.base_key(policy, "nominal"), touch=False)
        val = self.store.find_embeddings(self.embeds.base_key(policy, "val"), touch=False)
        if nom is None or val is None:
            return None
        r_nom = float(latest["r_nom"]) if latest else self.scores.resolve_r_nom(policy)[0]
        det, _, _ = self.scores.detector_for(self.ctx.settings[policy], len(nom[0]))
        det.fit(np.asarray(nom[1]))
        det.conformalize_scores(det.score_samples(np.asarray(val[1])), r_nom)
        det.r_nom_ = r_nom
        self._estimators[policy] = det
        return det

    def estimate(self, factor: Factor, indices: Sequence[int], on_progress: ProgressCallback | None = None
                 ) -> dict[str, dict[str, Any]]:
        """A preliminary prediction of ``factor`` from its kept edits among ``indices``, per policy
        whose S_nom and S_val are embedded already (module docstring)."""
        asm = self.assembly.assemble(factor, indices)
        out: dict[str, dict[str, Any]] = {}
        if not asm.kept:
            return out
        s = self.sets.observation_set("edit")
        for pc in self.config.policies:
            latest = self.store.latest_predictions(pc.name)
            det = self.estimator(pc.name, latest)
            if det is None:
                continue  # nothing to rank against yet (a cold run's first factors)
            obs = [s.data[i].with_images({cam: self.store.load_image(h) for cam, h in blobs.items()},
                                         factor=factor.name) for i, blobs in asm.kept]
            X = self.ctx.embedder(pc.name).embed(obs)
            self.stats["estimate_rows"] += len(obs)
            pred = det.predict_scores({factor.name: det.score_samples(np.asarray(X, dtype=np.float32))},
                                      {factor.name: asm.n_discarded})
            entry = pred.to_json({})["factors"][factor.name]
            entry.update(preliminary=True, n_edited=len(indices), n_critic_failures=asm.n_critic_failures)
            if latest is None:  # a cold run's first factors: nothing predicted yet
                latest = {"policy": pc.name, "tau": float(det.tau_), "r_nom": det.r_nom_, "factors": {}}
            merged = dict(latest)
            merged["factors"] = {**latest.get("factors", {}), factor.name: entry}
            merged["ranking"] = sorted((n for n, v in merged["factors"].items() if v.get("predicted_success") is not None),
                                       key=lambda n: (merged["factors"][n]["predicted_success"], n))
            merged.pop("evaluation", None)  # against the truth: for final predictions only
            self.store.save_predictions(pc.name, merged)
            out[pc.name] = entry
            if self.on_estimate is not None:
                self.on_estimate(pc.name, factor.name, entry)
        if out:
            self.outputs.write_predictions({})
            if on_progress:
                on_progress("estimate", 1, 1)
        return out
