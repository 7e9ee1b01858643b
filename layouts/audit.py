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

One observation's recording (``core.observation_audit.write_observation_recording``) has, on ``stage`` only:
``/observations/<obs>/<camera>`` (0), ``/edits/<factor>/<obs>/<camera>/candidates/<i>`` (1),
``.../<camera>/checks`` and ``.../chosen`` (2), ``/edits/<factor>/<obs>/neighbours/<policy>/<rank>``
and ``.../list`` (3), ``.../score/<policy>``, ``.../tau/<policy>``, ``.../verdict/<policy>`` (4).

Timelines: ``stage`` (sequence 0..5: original -> candidates -> decision -> embedding -> score ->
flag; select one observation's subtree to follow it), ``observation`` (sequence: the
observation's index in the edited set; scrub it to walk a factor's edits) and ``time``
(wall-clock timestamps of human overrides and threshold changes).
"""
from __future__ import annotations

from typing import Any, Sequence

STAGES = ("original", "candidates", "decision", "embedding", "score", "flag")


def _observation_views(factor: str, obs_id: str, cameras: Sequence[str], policies: Sequence[str],
                       n_candidates: int, k: int) -> Any:
    """One factor's stages for one observation: per camera original → candidates → checks and the
    kept one; beside them per policy the nearest S_nom observations and the score against τ."""
    import rerun.blueprint as rrb

    base = f"/edits/{factor}/{obs_id}"
    camera_rows = [
        rrb.Horizontal(
            rrb.Spatial2DView(origin=f"/observations/{obs_id}/{cam}", name=f"{cam}: original"),
            rrb.Grid(*[rrb.Spatial2DView(origin=f"{base}/{cam}/candidates/{i}", name=f"{cam}: candidate {i}")
                       for i in range(n_candidates)], grid_columns=max(1, min(n_candidates, 4)), name=f"{cam}: candidates"),
            rrb.TextDocumentView(origin=f"{base}/{cam}/checks", name=f"{cam}: critic's checks"),
            rrb.Spatial2DView(origin=f"{base}/{cam}/chosen", name=f"{cam}: kept"),
            column_shares=[1, 3, 2, 1],
        )
        for cam in cameras
    ]
    side = []
    for p in policies:
        side.append(rrb.Vertical(
            rrb.Horizontal(*[rrb.Spatial2DView(origin=f"{base}/neighbours/{p}/{r}", name=f"{p}: neighbour {r}")
                             for r in range(1, k + 1)]),
            rrb.TextDocumentView(origin=f"{base}/neighbours/{p}/list", name=f"{p}: nearest S_nom"),
            rrb.TextDocumentView(origin=f"{base}/verdict/{p}", name=f"{p}: score against tau"),
            row_shares=[2, 2, 1], name=p))
    side.append(rrb.TimeSeriesView(origin=base, name="score and tau", contents=[f"{base}/score/**", f"{base}/tau/**"]))
    return rrb.Horizontal(rrb.Vertical(*camera_rows), rrb.Vertical(*side), column_shares=[3, 2], name=factor)


def observation_blueprint(factor: str | Sequence[str], obs_id: str, cameras: Sequence[str] = ("overhead", "wrist"),
                          policies: Sequence[str] = (), n_candidates: int = 4, k: int = 3) -> Any:
    """One observation followed on the ``stage`` timeline (``roboart audit RUN --observation ID``):
    original → candidates → critic checks → embedding neighbours → score against τ, one tab per
    factor (``factor``: one name or several)."""
    import rerun.blueprint as rrb

    factors = [factor] if isinstance(factor, str) else list(factor)
    views = [_observation_views(f, obs_id, cameras, policies, n_candidates, k) for f in factors]
    return rrb.Blueprint(
        views[0] if len(views) == 1 else rrb.Tabs(*views, name=f"observation {obs_id}"),
        rrb.TimePanel(timeline="stage", state=rrb.PanelState.Expanded),
        collapse_panels=False,
    )


def observation_blueprint_for(store: Any, obs_id: str, factors: Sequence[str] | None = None) -> Any:
    """The observation layout for a run store: the factors that edited it (or ``factors``), its cameras,
    the run's policies, as many candidate views as the edits have and the run's k."""
    names = list(factors) if factors else [f.name for f in store.factors()]
    names = [f for f in names if any(store.candidates(obs_id, f, c) for c in (store.factor(f).prompts if
                                                                                store.factor(f) else ()))] or names
    cameras = list((store.config or {}).get("cameras") or []) or list(store.factor(names[0]).prompts)
    n = max([len(store.candidates(obs_id, f, c)) for f in names for c in cameras] or [1])
    ks = [int((store.thresholds(p) or [{}])[-1].get("k") or 0) for p in store.policies()]
    return observation_blueprint(names, obs_id, cameras, store.policies(), n_candidates=max(n, 1),
                                 k=max(ks or [3]) or 3)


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
