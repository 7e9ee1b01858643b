"""Human review decisions out of one run and into another.

A reviewer's accept / reject / choose-candidate decisions (the overrides table, see
``core/editrecords.py``) are exported as JSON or CSV (the dashboard's "Export decisions") and
imported into another run (``roboart run CONFIG --out RUN --import-decisions decisions.json``).

A decision names a candidate by its index, so it is applied only to the same candidates: a record
matches a cell of the target run when the observation id, factor and camera are the same **and** the
cell's current candidates have the same content key, the SHA-256 over their PNG blob hashes in order
(blobs are content-addressed, so equal keys mean the very same images in the same order). Any other
record is skipped and counted by reason; nothing is applied half.

Record fields (both formats): ``obs_id, factor, camera, accepted, best, reason, reviewer,
created_at, content_key, edit_key, n_candidates``. JSON: ``{"format": "roboart-decisions",
"version": 1, "decisions": [...]}``; CSV: one header row, ``accepted`` as true/false, an empty
``best`` for a rejection.

A decisions file comes from someone else, so it is read as untrusted input. The CSV is opened in
spreadsheets: a text cell that starts with ``=``, ``+``, ``-``, ``@``, a tab or a carriage return
would run as a formula there, so the export puts a single quote in front of it (OWASP's advice;
also in front of a cell that starts with a quote, so that the import, which takes exactly that
quote away again, reads back every value as it was). Reading is bounded (:data:`MAX_BYTES`,
:data:`MAX_DECISIONS`, :data:`MAX_FIELD_CHARS`, number sizes) and every problem,
an encoding that is not UTF-8, deep nesting and ``Infinity`` included, is one :class:`DecisionsFileError` line.
"""
from __future__ import annotations

import csv
import hashlib
import io
import json
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Sequence

from .errors import RoboartError

FORMAT = "roboart-decisions"
VERSION = 1
FIELDS = ("obs_id", "factor", "camera", "accepted", "best", "reason", "reviewer", "created_at", "content_key",
          "edit_key", "n_candidates", "history")
# Bounds on a file from outside: a run has at most a few 100k reviewed cells of ~400 bytes each.
MAX_BYTES = 256 * 1024 * 1024  # a whole file, read at most this far
MAX_DECISIONS = 1_000_000  # records in one file
MAX_FIELD_CHARS = 100_000  # one field (a reviewer's reason is the long one)
MAX_INT_DIGITS = 18  # a candidate index or count: a 5000-digit number is no index
FORMULA_START = ("=", "+", "-", "@", "\t", "\r")  # what makes a spreadsheet cell a formula (OWASP)


class DecisionsFileError(RoboartError):
    """A decisions file that cannot be read (the message is one line naming the file and the problem)."""


def content_key(blobs: Sequence[str]) -> str:
    """The candidates' identity: SHA-256 over their blob hashes, in candidate order."""
    return hashlib.sha256("\n".join(blobs).encode()).hexdigest()


def cell_content_key(store: Any, obs_id: str, factor: str, camera: str) -> str | None:
    """The content key of a cell's current candidates (None: the cell is not edited in this run)."""
    cands = store.candidates(obs_id, factor, camera)
    return content_key([blob for _i, blob, _p in cands]) if cands else None


def export_decisions(store: Any) -> list[dict[str, Any]]:
    """Every human decision that applies to the run's current candidates (the latest per cell)."""
    out = []
    for (obs_id, factor, camera), cell in sorted(store.review_cells().items()):
        row = cell["override"]
        if row is None:
            continue
        out.append({"obs_id": obs_id, "factor": factor, "camera": camera, "accepted": bool(row["accepted"]),
                    "best": None if row["best"] is None else int(row["best"]), "reason": row["reason"] or "",
                    "reviewer": row.get("reviewer") or "", "created_at": row["created_at"],
                    "content_key": content_key(cell["blobs"]), "edit_key": cell["edit_key"],
                    "n_candidates": len(cell["blobs"]),
                    "history": [_entry(h) for h in store.history(obs_id, factor, camera)]})
    return out


def _entry(h: dict[str, Any]) -> dict[str, Any]:
    """One review history entry as exported."""
    return {k: h.get(k) for k in ("created_at", "reviewer", "action", "accepted", "best", "source", "previous")}


def _value_words(v: dict[str, Any] | None) -> str:
    if not v or v.get("accepted") is None:
        return "no decision"
    what = f"keep {v.get('best')}" if v["accepted"] else "reject"
    return f"{v.get('source') or 'human'} {what}"


def history_text(history: Sequence[dict[str, Any]] | None) -> str:
    """A cell's history on one line (the CSV's ``history`` column): 'when who action: value (was: value)'."""
    return " | ".join(f"{h.get('created_at') or ''} {h.get('reviewer') or '?'} {h.get('action')}: "
                      f"{_value_words(h)} (was: {_value_words(h.get('previous'))})" for h in history or ())


def decisions_json(records: Sequence[dict[str, Any]], run: str = "") -> str:
    return json.dumps({"format": FORMAT, "version": VERSION, "run": run, "decisions": list(records)}, indent=2)


def csv_cell(value: Any) -> Any:
    """A text cell a spreadsheet shows as text: one that would start a formula gets a leading quote."""
    if isinstance(value, str) and value[:1] in (*FORMULA_START, "'"):
        return "'" + value
    return value


def csv_value(cell: str) -> str:
    """The value :func:`csv_cell` wrote (its leading quote taken away again)."""
    if cell[:1] == "'" and cell[1:2] in (*FORMULA_START, "'"):
        return cell[1:]
    return cell


def decisions_csv(records: Sequence[dict[str, Any]]) -> str:
    buf = io.StringIO()
    # RFC 4180's CRLF: the writer then quotes every field holding a CR or LF (with "\n" alone it left a
    # CR unquoted, and the file unreadable)
    w = csv.DictWriter(buf, fieldnames=FIELDS, lineterminator="\r\n")
    w.writeheader()
    for r in records:
        w.writerow({**{k: csv_cell(r.get(k, "")) for k in FIELDS}, "accepted": "true" if r["accepted"] else "false",
                    "best": "" if r.get("best") is None else int(r["best"]),
                    "history": csv_cell(history_text(r.get("history")))})
    return buf.getvalue()


def write_decisions(store: Any, stem: str = "decisions") -> tuple[Path, Path, int]:
    """Write ``RUN/<stem>.json`` and ``RUN/<stem>.csv``; returns (json path, csv path, number of decisions)."""
    records = export_decisions(store)
    j = store.write_file(f"{stem}.json", decisions_json(records, str(store.root)))
    c = store.write_file(f"{stem}.csv", decisions_csv(records))
    return j, c, len(records)


def _read_text(p: Path) -> str:
    """The file's text: a regular file, at most MAX_BYTES, UTF-8 (a BOM allowed)."""
    try:
        if not p.is_file():
            raise DecisionsFileError(f"{p}: cannot read the decisions file (no such regular file)")
        with p.open("rb") as fh:
            raw = fh.read(MAX_BYTES + 1)
    except OSError as exc:
        raise DecisionsFileError(f"{p}: cannot read the decisions file ({exc.strerror or exc})") from None
    if len(raw) > MAX_BYTES:
        raise DecisionsFileError(f"{p}: larger than {MAX_BYTES // 2**20} MiB, no decisions file the dashboard writes")
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise DecisionsFileError(f"{p}: not UTF-8 text (byte {exc.start}); the dashboard writes UTF-8, "
                                 f"save the file as UTF-8") from None


def _json_int(s: str) -> int:
    if len(s.lstrip("-")) > MAX_INT_DIGITS:
        raise ValueError(f"a number of {len(s)} digits")
    return int(s)


def _json_constant(s: str) -> Any:
    raise ValueError(f"{s} is no JSON number")


def read_decisions(path: str | Path) -> list[dict[str, Any]]:
    """The records of a decisions file (JSON or CSV, told apart by content), checked field by field."""
    p = Path(path)
    text = _read_text(p)
    if text.lstrip().startswith("{"):
        try:
            data = json.loads(text, parse_int=_json_int, parse_constant=_json_constant)
        except json.JSONDecodeError as exc:
            raise DecisionsFileError(f"{p}: not valid JSON ({exc})") from None
        except RecursionError:  # the format nests 3 levels; Python's parser stops at its recursion limit
            raise DecisionsFileError(f"{p}: JSON nested too deeply, not a roboart decisions file") from None
        except ValueError as exc:  # Infinity / NaN, a number of thousands of digits
            raise DecisionsFileError(f"{p}: not valid JSON for a decisions file ({str(exc)[:200]})") from None
        if not isinstance(data, dict) or data.get("format") != FORMAT or not isinstance(data.get("decisions"), list):
            raise DecisionsFileError(f"{p}: not a roboart decisions file (expected {{\"format\": \"{FORMAT}\", "
                                     f"\"decisions\": [...]}}, as the dashboard's Export decisions writes)")
        rows: list[Any] = data["decisions"]
        if len(rows) > MAX_DECISIONS:
            raise DecisionsFileError(f"{p}: {len(rows)} decisions, more than the {MAX_DECISIONS} one file may hold")
    else:
        reader = csv.DictReader(io.StringIO(text, newline=""))  # CRs inside quoted fields kept
        try:
            missing = [f for f in ("obs_id", "factor", "camera", "accepted", "best", "content_key")
                       if f not in (reader.fieldnames or [])]
            if missing:
                raise DecisionsFileError(f"{p}: not a roboart decisions CSV (no column {', '.join(missing)})")
            rows = []
            for row in reader:
                if len(rows) >= MAX_DECISIONS:
                    raise DecisionsFileError(f"{p}: more than the {MAX_DECISIONS} decisions one file may hold")
                rows.append({k: csv_value(v) if isinstance(v, str) else v for k, v in row.items()})
        except csv.Error as exc:  # e.g. a field larger than csv's limit (128 kB)
            raise DecisionsFileError(f"{p}: not a readable CSV (line {reader.line_num}: {exc})") from None
    return [_record(p, i, r) for i, r in enumerate(rows, 1)]


def _short(v: Any) -> str:
    s = repr(v)
    return s if len(s) <= 60 else f"{s[:40]}… ({len(s)} characters)"


def _record(path: Path, n: int, r: Any) -> dict[str, Any]:
    where = f"{path}: decision {n}"
    if not isinstance(r, dict):
        raise DecisionsFileError(f"{where} is not an object")
    for f in ("obs_id", "factor", "camera", "content_key"):
        if not isinstance(r.get(f), str) or not r[f]:
            raise DecisionsFileError(f"{where}: field '{f}' must be a non-empty string")
    for f in FIELDS:
        v = r.get(f)
        if f == "history":  # exported for the reader; an import applies the decision, not its history
            continue
        if v is not None and not isinstance(v, (str, int, float, bool)):
            raise DecisionsFileError(f"{where}: field '{f}' must be a string or a number, got {type(v).__name__}")
        if isinstance(v, str) and len(v) > MAX_FIELD_CHARS:
            raise DecisionsFileError(f"{where}: field '{f}' is {len(v)} characters long, more than {MAX_FIELD_CHARS}")
    acc = r.get("accepted")
    if isinstance(acc, str) and acc.strip().lower() in ("true", "false"):
        acc = acc.strip().lower() == "true"
    if not isinstance(acc, bool):
        raise DecisionsFileError(f"{where}: field 'accepted' must be true or false, got {_short(acc)}")
    best = r.get("best")
    if best in ("", None):
        best = None
    else:
        try:
            if isinstance(best, bool) or (isinstance(best, float) and not (best.is_integer() and abs(best) < 1e15)) \
                    or (isinstance(best, str) and len(best.strip()) > MAX_INT_DIGITS):
                raise ValueError(best)
            best = int(best)
        except (TypeError, ValueError, OverflowError):
            raise DecisionsFileError(f"{where}: field 'best' must be a candidate index, got {_short(best)}") from None
    if acc and (best is None or best < 0):
        raise DecisionsFileError(f"{where}: an accepting decision needs 'best', the candidate index")
    return {"obs_id": r["obs_id"], "factor": r["factor"], "camera": r["camera"], "accepted": acc,
            "best": best if acc else None, "reason": str(r.get("reason") or ""),
            "reviewer": str(r.get("reviewer") or ""), "created_at": str(r.get("created_at") or ""),
            "content_key": r["content_key"]}


@dataclass
class ImportReport:
    """What an import did: decisions applied, already there, and skipped (by reason)."""

    source: str
    applied: int = 0
    unchanged: int = 0
    skipped: Counter = field(default_factory=Counter)

    def line(self) -> str:
        skipped = sum(self.skipped.values())
        why = ", ".join(f"{n} {reason}" for reason, n in sorted(self.skipped.items()))
        return (f"decisions from {self.source}: {self.applied} applied, {self.unchanged} already there, "
                f"{skipped} skipped" + (f" ({why})" if why else ""))


def import_decisions(store: Any, records: Sequence[dict[str, Any]], source: str = "a decisions file") -> ImportReport:
    """Apply each record to the cell with the same observation, factor, camera and candidates."""
    report = ImportReport(source)
    cells = store.review_cells()
    for r in records:
        cell = cells.get((r["obs_id"], r["factor"], r["camera"]))
        if cell is None:
            report.skipped["not edited in this run"] += 1
            continue
        if content_key(cell["blobs"]) != r["content_key"]:
            report.skipped["other candidates"] += 1
            continue
        if r["accepted"] and not 0 <= int(r["best"]) < len(cell["blobs"]):
            report.skipped["candidate index out of range"] += 1
            continue
        cur = cell["override"]
        if cur is not None and bool(cur["accepted"]) == r["accepted"] and cur["best"] == r["best"]:
            report.unchanged += 1
            continue
        reason = r["reason"] or ("accepted" if r["accepted"] else "rejected") + " by a human reviewer"
        store.set_override(r["obs_id"], r["factor"], r["camera"], r["accepted"], r["best"],
                           f"{reason} (imported from {source})", reviewer=r["reviewer"] or None, action="import")
        report.applied += 1
    return report
