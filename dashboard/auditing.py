"""The audit recording's upkeep in the dashboard: ``RUN/audit.rrd`` re-written in the background
after overrides and threshold changes (once they rest), on the "Write audit recording now" button,
and its state on the page's header (how often written, when, or why not).

:class:`AuditMixin` is part of :class:`~roboart.dashboard.model.DashboardModel` (it uses the model's
``store``, ``jobs``, ``dirty`` and ``message``).
"""
from __future__ import annotations

import sys
import threading
import time

from ..layouts.audit import blueprint_for


class AuditMixin:
    """The audit part of the dashboard model."""

    def _init_audit(self, enabled: bool) -> None:
        self.audit_enabled = enabled
        self._audit_due: float | None = None
        self._audit_force = False  # the "Write audit recording now" button
        self._audit_thread: threading.Thread | None = None
        self.audit_writes = 0
        self.audit_error: str | None = None  # why the last write of audit.rrd failed (shown on the page)
        self.audit_written_at: float | None = None  # wall-clock time of the last successful write
        self.audit_requested = False  # the button asked for a write: its outcome is reported in `message`

    def schedule_audit(self) -> None:
        if self.audit_enabled:
            self._audit_due = time.time()

    def request_audit(self) -> None:
        """The "Write audit recording now" button: a write at the next render tick, reported back."""
        self.audit_requested = True
        self._audit_force = True
        self._audit_due = time.time()
        self.dirty.mark("status")

    def audit_status(self) -> str:
        """The header's audit line (Markdown, the error text escaped by the caller)."""
        if not self.audit_enabled:
            return "audit off"
        if self.audit_error is not None:
            return "**audit recording NOT written**"
        if self.audit_written_at is None:
            path = self.store.root / "audit.rrd"
            if path.is_file():  # written by a pipeline run (roboart run, or the sample's fill)
                return f"audit on disk (written {time.strftime('%H:%M:%S', time.localtime(path.stat().st_mtime))})"
            return "audit not written yet"
        return f"audit written {self.audit_writes}× (last {time.strftime('%H:%M:%S', time.localtime(self.audit_written_at))})"

    def note_audit(self, error: str | None) -> None:
        """A pipeline run wrote the audit (``error`` None) or could not (the one-line reason): on the page."""
        self.audit_error = error
        if error is None:
            self.audit_writes += 1  # the header counts every write, the pipeline's too
            self.audit_written_at = time.time()
        self.dirty.mark("status")

    def flush_audit(self, settle_s: float = 2.0, force: bool = False, wait: bool = True) -> bool:
        """Re-write audit.rrd once changes rested ``settle_s`` (at once after the button).

        ``wait=False`` writes in a background thread (a large run takes seconds); returns whether
        a write was started.
        """
        due, force = self._audit_due, force or self._audit_force
        if due is None or (not force and time.time() - due < settle_s) or self.jobs.busy:
            return False
        if self._audit_thread is not None and self._audit_thread.is_alive():
            return False
        self._audit_due, self._audit_force = None, False
        self.dirty.mark("status")

        requested, self.audit_requested = self.audit_requested, False

        def write() -> None:
            from roboart.core.audit import audit_failure, write_run_recording

            path = self.store.root / "audit.rrd"
            try:
                write_run_recording(self.store, path, blueprint=blueprint_for(self.store))
            except Exception as exc:
                error = audit_failure(exc)
                if error != self.audit_error:  # once per distinct failure, not after every factor
                    print(f"roboart dashboard: audit recording not written: {error}", file=sys.stderr, flush=True)
                self.audit_error = error
                if requested:
                    self.message = f"Audit recording could not be written: {error}"
            else:
                self.audit_writes += 1
                self.audit_error, self.audit_written_at = None, time.time()
                if requested:
                    self.message = f"Audit recording written: {path} ({time.strftime('%H:%M:%S')})"
            self.dirty.mark("status")

        if wait:
            write()
        else:
            self._audit_thread = threading.Thread(target=write, name="roboart-audit", daemon=True)
            self._audit_thread.start()
        return True
