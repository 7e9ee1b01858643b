"""Shared by the CLI probes: the one-line-error check and the tiny observation sets."""
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "core"))  # the pipeline doubles
from pipeline_doubles import make_sets  # noqa: E402

from roboart.cli import main  # noqa: E402


def one_line_error(capsys, argv) -> str:
    """Run the CLI in-process (an exception escaping main() is what prints a traceback); assert
    exit status 2 and exactly one ``roboart: error:`` line on stderr; return that line."""
    try:
        rc = main([str(a) for a in argv])
    except BaseException as exc:  # noqa: BLE001 - that is the failure being probed
        pytest.fail(f"traceback instead of one line: {type(exc).__name__}: {exc}")
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert rc == 2, err
    assert len(lines) == 1 and lines[0].startswith("roboart: error: ") and "Traceback" not in err, err
    return lines[0]


@pytest.fixture(scope="module")
def sets(tmp_path_factory):
    return make_sets(tmp_path_factory.mktemp("sets"))
