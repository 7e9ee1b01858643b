"""Rerun blueprints for a run's audit recording, as pure functions (no recording, no viewer).

The entity tree they lay out is the one ``roboart.core.audit`` writes::

    /run/config                                    static TextDocument
    /factors/<factor>/prompt/<camera>              static TextDocument
    /observations/<obs>/<camera>                   Image       stage 0 (the original, once)
    /edits/<factor>/<obs>/<camera>/candidates      Image       stage 1 (all candidates, left to right)
    /edits/<factor>/<obs>/<camera>/decision        TextDocument stage 2 (critic), "time" (human)
    /edits/<factor>/<obs>/<camera>/chosen          Image       stage 2
    /edits/<factor>/<obs>/<camera>/override        TextLog     "time" (each human override)
    /edits/<factor>/<obs>/embedding/<policy>       BarChart    stage 3
    /edits/<factor>/<obs>/score/<policy>           Scalars     stage 4
    /edits/<factor>/<obs>/flag/<policy>            TextLog     stage 5
    /overview/<factor>/<camera>                    Image       "observation" (the kept edits)
    /overview/<factor>/score/<policy>              Scalars     "observation"
    /thresholds/<policy>/tau, /r_nom               Scalars     "time" (threshold history)

Timelines: ``stage`` (sequence 0..5: original -> candidates -> decision -> embedding -> score ->
flag; select one observation's subtree to follow it), ``observation`` (sequence: the
observation's index in the edited set; scrub it to walk a factor's edits) and ``time``
(wall-clock timestamps of human overrides and threshold changes).
"""
from __future__ import annotations

from typing import Any, Sequence

STAGES = ("original", "candidates", "decision", "embedding", "score", "flag")


def observation_blueprint(factor: str, obs_id: str, cameras: Sequence[str] = ("overhead", "wrist"),
                          policies: Sequence[str] = ()) -> Any:
    """One observation's timeline: per camera the original, candidates and choice; decision, score."""
    import rerun.blueprint as rrb

    base = f"/edits/{factor}/{obs_id}"
    camera_rows = [
        rrb.Horizontal(
            rrb.Spatial2DView(origin=f"/observations/{obs_id}/{cam}", name=f"{cam}: original"),
            rrb.Spatial2DView(origin=f"{base}/{cam}/candidates", name=f"{cam}: candidates"),
            rrb.Spatial2DView(origin=f"{base}/{cam}/chosen", name=f"{cam}: chosen"),
            rrb.TextDocumentView(origin=f"{base}/{cam}/decision", name=f"{cam}: decision"),
            column_shares=[1, 2, 1, 1],
        )
        for cam in cameras
    ]
    side = [rrb.TimeSeriesView(origin=f"{base}/score", name="score vs tau",
                               contents=[f"{base}/score/**"] + [f"/thresholds/{p}/tau" for p in policies]),
            rrb.TextLogView(origin=base, name="flags and overrides"),
            rrb.BarChartView(origin=f"{base}/embedding", name="embedding (first dims)")]
    return rrb.Blueprint(
        rrb.Horizontal(rrb.Vertical(*camera_rows), rrb.Vertical(*side), column_shares=[3, 1]),
        rrb.TimePanel(timeline="stage", state=rrb.PanelState.Expanded),
        collapse_panels=False,
    )


def run_blueprint(factors: Sequence[str] = (), cameras: Sequence[str] = ("overhead", "wrist"),
                  policies: Sequence[str] = ()) -> Any:
    """The default layout of ``roboart audit``: one tab per factor (scrub its observations on the
    ``observation`` timeline: kept edits per camera and scores), thresholds and decisions beside."""
    import rerun.blueprint as rrb

    factor_tabs = [
        rrb.Vertical(
            rrb.Horizontal(*[rrb.Spatial2DView(origin=f"/overview/{f}/{cam}", name=f"{f}: {cam} (kept edit)")
                             for cam in cameras]),
            rrb.TimeSeriesView(origin=f"/overview/{f}/score", name=f"{f}: anomaly score per observation"),
            name=f,
        )
        for f in factors
    ]
    threshold_view = rrb.TimeSeriesView(origin="/thresholds", name="threshold history (tau, R_nom; timeline: time)")
    overrides = rrb.TextLogView(origin="/edits", name="flags and human overrides")
    config = rrb.TextDocumentView(origin="/run", name="run configuration")
    main = rrb.Tabs(*factor_tabs, name="factors") if factor_tabs else rrb.Spatial2DView(origin="/observations",
                                                                                         name="observations")
    return rrb.Blueprint(
        rrb.Horizontal(main, rrb.Vertical(threshold_view, overrides, config), column_shares=[3, 2]),
        rrb.TimePanel(timeline="observation", state=rrb.PanelState.Expanded),
        collapse_panels=False,
    )


def blueprint_for(store: Any) -> Any:
    """The run layout for a run store: its factors, cameras (the config's, else the first factor's
    prompts) and policies. What front ends pass to ``core.audit.write_run_recording``."""
    cameras = list((store.config or {}).get("cameras") or [])
    factors = store.factors()
    if not cameras and factors:
        cameras = list(factors[0].prompts)
    return run_blueprint([f.name for f in factors], cameras or ["overhead", "wrist"], store.policies())
