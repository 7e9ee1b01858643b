"""Probes (F7, F8): a decisions file from someone else, into ``roboart run --import-decisions``,
and the CSV the dashboard's Export decisions writes, opened in a spreadsheet.

F8: a reviewer's name or reason that starts with ``=``, ``+``, ``-``, ``@``, a tab or a CR is a
formula in a spreadsheet; the export writes it as text (a leading quote, OWASP's advice) and the
import reads back every value exactly as it was.

F7: every hostile file is one :class:`DecisionsFileError` line (the CLI prints a RoboartError as
one line), never another exception, and reading is bounded.
"""
from __future__ import annotations

import csv
import io
import json

import pytest

from roboart.core.errors import RoboartError
from roboart.core.review_decisions import DecisionsFileError, decisions_csv, decisions_json, read_decisions

KEY = "a" * 64
BASE = {"obs_id": "o1", "factor": "lamp", "camera": "overhead", "accepted": True, "best": 1, "reason": "ok",
        "reviewer": "ann", "created_at": "2026-01-01T00:00:00", "content_key": KEY, "edit_key": "e1",
        "n_candidates": 2}
FORMULAS = ["=HYPERLINK(\"http://evil.example.com\",\"x\")", "+1+cmd|' /C calc'!A0", "-2+3", "@SUM(A1:A9)",
            "\t=1+1", "\r=1+1", "'=already quoted", "'plain quote", "=", "a=b", "x\r\ny"]


def _cells(text: str) -> list[list[str]]:
    return list(csv.reader(io.StringIO(text, newline="")))


@pytest.mark.parametrize("value", FORMULAS)
def test_csv_export_neutralises_formulas_and_reads_back(tmp_path, value):
    rec = dict(BASE, obs_id=value, factor=value, camera=value, reason=value, reviewer=value)
    text = decisions_csv([rec])
    header, row = _cells(text)
    for name in ("obs_id", "factor", "camera", "reason", "reviewer"):
        cell = row[header.index(name)]
        assert cell[:1] not in ("=", "+", "-", "@", "\t", "\r"), (name, cell)
    p = tmp_path / "d.csv"
    p.write_bytes(text.encode())
    [back] = read_decisions(p)
    for name in ("obs_id", "factor", "camera", "reason", "reviewer"):
        assert back[name] == value, (name, back[name])
    # the JSON export needs no such care and agrees
    j = tmp_path / "d.json"
    j.write_text(decisions_json([rec]))
    assert read_decisions(j) == [back]


def _json(decisions) -> str:
    return json.dumps({"format": "roboart-decisions", "version": 1, "decisions": decisions})


def _hostile() -> dict[str, bytes]:
    good = _json([BASE])
    csv_head = ",".join(BASE) + "\n"
    return {
        "Infinity as best": good.replace('"best": 1', '"best": Infinity').encode(),
        "NaN as best": good.replace('"best": 1', '"best": NaN').encode(),
        "-Infinity as n_candidates": good.replace('"n_candidates": 2', '"n_candidates": -Infinity').encode(),
        "5000-digit best": good.replace('"best": 1', '"best": ' + "9" * 5000).encode(),
        "5000-digit best in CSV": (csv_head + f"o1,lamp,overhead,true,{'9' * 5000},,,,{KEY},,2\n").encode(),
        "1e400 as best": good.replace('"best": 1', '"best": 1e400').encode(),
        "deep nesting": ('{"format": "roboart-decisions", "decisions": ' + "[" * 100_000 + "]" * 100_000 + "}").encode(),
        "nested field": _json([dict(BASE, reason={"a": [[[[1]]]]})]).encode(),
        "non-UTF-8": _json([dict(BASE, reason="cafe")]).replace("cafe", "caf\u00e9").encode("latin-1"),
        "UTF-16": _json([BASE]).encode("utf-16"),
        "UTF-16 CSV": decisions_csv([BASE]).encode("utf-16"),
        "CSV field > 128 kB": (csv_head + f"o1,lamp,overhead,true,1,{'x' * 200_000},,,{KEY},,2\n").encode(),
        "quoted CSV field > 128 kB": (csv_head + f'o1,lamp,overhead,true,1,"{"x" * 200_000}",,,{KEY},,2\n').encode(),
        "unterminated quote": (csv_head + f'o1,lamp,overhead,true,1,"open,,,{KEY},,2\n').encode(),
        "reason of 1 MB": _json([dict(BASE, reason="x" * 1_000_000)]).encode(),
        "best as a list": _json([dict(BASE, best=[1])]).encode(),
        "best as true": _json([dict(BASE, best=True)]).encode(),
    }


@pytest.mark.parametrize("name", list(_hostile()))
def test_hostile_file_is_one_line(tmp_path, name):
    p = tmp_path / "decisions"
    p.write_bytes(_hostile()[name])
    try:
        read_decisions(p)
    except RoboartError as exc:
        assert isinstance(exc, DecisionsFileError)
        msg = str(exc)
        assert "\n" not in msg and len(msg) < 600 and str(p) in msg, msg
    else:
        pytest.fail(f"{name}: read without an error")


def test_not_a_regular_file(tmp_path):
    with pytest.raises(DecisionsFileError, match="regular file"):
        read_decisions(tmp_path)


def test_size_capped_while_reading(tmp_path, monkeypatch):
    import roboart.core.review_decisions as rd

    monkeypatch.setattr(rd, "MAX_BYTES", 1000)
    p = tmp_path / "d.json"
    p.write_text(_json([BASE] * 50))
    with pytest.raises(DecisionsFileError, match="larger than"):
        read_decisions(p)
