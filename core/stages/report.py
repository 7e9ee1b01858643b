"""Report and audit: the run's output files, each rewritten only when what it shows changed.

``predictions.json`` and ``report.md`` are small and rewritten by every run. ``audit.rrd`` is
large (every edit's candidates, per policy its embeddings and scores: seconds to write), so it is
rewritten only when its content key changed: :func:`audit_content_key` hashes everything
``core.audit.write_run_recording`` reads from the store (configuration, factors, observation
sets, each cell's current edit, critic verdict and override, the override and threshold
histories, each set's current embeddings and scores, the latest predictions), the recording code
itself and the rerun-sdk version. The key of the recording on disk is kept beside it in
``audit.rrd.key``. The recording is one file: a changed threshold or decision rewrites all of it
(the JPEG strips of the candidates are cached in ``RUN/audit-cache/``, so a rewrite encodes
nothing again).

Inputs: the run context (its store: what the predictions, report and recording show; its stats,
for the report) and, for predictions.json, the policies' new predictions. Outputs: the three files
in the run directory; ``OutputStage.audit_path`` / ``audit_error`` say how the recording went.
"""
from __future__ import annotations

import hashlib
import json
import logging
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Mapping

from ..cachekeys import canonical_json

if TYPE_CHECKING:  # the audit's readers (the dashboard) import this module without a run
    from .context import RunContext

log = logging.getLogger("roboart.pipeline")

AUDIT_FILE = "audit.rrd"
KEY_SUFFIX = ".key"


class OutputStage:
    """predictions.json, report.md and audit.rrd of one run (module docstring). ``audit``: write
    the recording after every run; ``audit_layout``: store -> the Rerun blueprint stored with it
    (the front end passes it, core imports no layouts: roboart.layouts.audit.blueprint_for; None:
    the viewer's own layout)."""

    def __init__(self, ctx: RunContext, audit: bool = True, audit_layout: Callable[[Any], Any] | None = None) -> None:
        self.ctx, self.store, self.stats = ctx, ctx.store, ctx.stats
        self.audit, self.audit_layout = audit, audit_layout
        self.audit_error: str | None = None  # why audit.rrd could not be written (None: written or not tried)
        self.audit_path: Path | None = None  # audit.rrd once written

    def write_predictions(self, results: Mapping[str, Mapping[str, Any]]) -> Path:
        """predictions.json: every policy's latest predictions, ``results`` (policy -> new ones) first."""
        merged = {}
        for name in self.store.policies():
            latest = self.store.latest_predictions(name)
            if latest is not None:
                merged[name] = latest
        merged.update(results)
        return self.store.write_file("predictions.json", json.dumps({"policies": merged}, indent=2, allow_nan=False))

    def write_report_and_audit(self) -> None:
        from ..report import render_report

        self.store.write_file("report.md", render_report(self.store, stats=dict(self.stats)))
        if self.audit:
            self.write_audit()

    def write_audit(self, force: bool = False) -> str | None:
        """Write RUN/audit.rrd unless the recording there has this run's content key already
        (``force``: write anyway). Returns None when it is current, else the one-line reason it
        was not written (also kept in ``audit_error``): the audit is a secondary output, the
        predictions and report are saved before it, so a failure here is reported, never raised."""
        path = self.store.root / AUDIT_FILE
        key = audit_content_key(self.store, self.audit_layout)
        if not force and audit_is_current(self.store.root, key):
            self.stats["audit_unchanged"] += 1
            self.audit_path, self.audit_error = path, None
            return None
        from ..audit import audit_failure, write_run_recording
        from ..audit_images import prepare

        try:
            if self.ctx.config.execution.backend == "local":  # its images on the edit stage's workers first
                self.stats["audit_images_made"] += prepare(self.store, self.ctx.calls.worker_pool())
            blueprint = self.audit_layout(self.store) if self.audit_layout is not None else None
            self.audit_path = write_run_recording(self.store, path, blueprint=blueprint)
            self.audit_error = None
            self.stats["audit_writes"] += 1
            remember_audit_key(self.store.root, key)
        except Exception as exc:
            self.audit_error = audit_failure(exc)
            remember_audit_key(self.store.root, None)
            log.warning("audit recording not written (predictions and report are saved): %s", self.audit_error)
        return self.audit_error


def audit_content_key(store: Any, layout: Any = None) -> str:
    """The content key of the audit recording ``store`` would get (see the module docstring)."""
    h = hashlib.sha256()

    def part(name: str, value: Any) -> None:
        h.update(name.encode())
        h.update(canonical_json(value).encode())
        h.update(b"\0")

    part("code", [_source_hash("roboart.core.audit"), _source_hash(getattr(layout, "__module__", None)),
                  _version("rerun-sdk")])
    part("config", store.config)
    part("factors", [f.to_json() for f in store.factors()])
    for set_name in ("nominal", "val", "edit"):
        part(f"observations/{set_name}", store.observation_rows(set_name))
    cells = store.review_cells()
    part("cells", [[list(k), c["edit_key"], c["blobs"], _decision(c["critic"]),
                    None if c["override"] is None else c["override"].get("id")]
                   for k, c in sorted(cells.items())])
    part("overrides", store.overrides())
    part("thresholds", [{k: v for k, v in t.items()} for t in store.thresholds()])
    for policy in store.policies():
        recs = store.embedding_records(policy)  # latest used first
        current: dict[str, str] = {}
        for r in recs:
            current.setdefault(r["set_name"], r["cache_key"])
        part(f"embeddings/{policy}", sorted(current.items()))
        part(f"scores/{policy}", {name: _scores_digest(store, policy, name) for name in sorted(current)})
        part(f"predictions/{policy}", store.latest_predictions(policy))
    return h.hexdigest()


def audit_is_current(root: Path, key: str) -> bool:
    """Whether RUN/audit.rrd exists and was written for ``key``."""
    path, keyfile = root / AUDIT_FILE, root / (AUDIT_FILE + KEY_SUFFIX)
    try:
        return path.is_file() and keyfile.read_text().strip() == key
    except OSError:
        return False


def remember_audit_key(root: Path, key: str | None) -> None:
    """Record the key of the recording just written (None: it was not written, forget any)."""
    keyfile = root / (AUDIT_FILE + KEY_SUFFIX)
    if key is None:
        keyfile.unlink(missing_ok=True)
    else:
        from ..blobstore import atomic_write

        atomic_write(keyfile, (key + "\n").encode(), fsync=False)


def _decision(d: Any) -> Any:
    return None if d is None else [bool(d.accepted), d.best, d.source, d.checks]


def _scores_digest(store: Any, policy: str, set_name: str) -> Any:
    got = store.scores(policy, set_name)
    if got is None:
        return None
    ids, scores = got
    return hashlib.sha256(canonical_json([ids, [float(v) for v in scores]]).encode()).hexdigest()


def _source_hash(module: str | None) -> str | None:
    if not module:
        return None
    import importlib.util

    spec = importlib.util.find_spec(module)
    if spec is None or not spec.origin or not Path(spec.origin).is_file():
        return None
    return hashlib.sha256(Path(spec.origin).read_bytes()).hexdigest()


def _version(dist: str) -> str | None:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None
