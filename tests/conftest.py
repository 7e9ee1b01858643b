"""Shared test configuration: where tests keep artifacts (screenshots) for humans to look at."""
import os
from pathlib import Path

# OpenMP threads that spin while waiting for descheduled peers make small torch matmuls ~10x slower
# on a loaded 2-core machine (measured by benchmarks/bench_scoring.py); must be set before torch loads.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
# the weights' content hashes of the tiny test models stay out of the user's ~/.cache
if "ROBOART_HASH_CACHE" not in os.environ:
    import tempfile

    os.environ["ROBOART_HASH_CACHE"] = os.path.join(tempfile.mkdtemp(prefix="roboart-test-hashes-"), "file-hashes")

import pytest

ARTIFACTS = Path(__file__).resolve().parent.parent / "test-artifacts"


# a browser test takes under 90 s on two loaded cores (ROBOART_BROWSER_LIMIT_S: for the watchdog's own test)
BROWSER_LIMIT_S = float(os.environ.get("ROBOART_BROWSER_LIMIT_S", "300"))


@pytest.fixture(autouse=True)
def _browser_watchdog(request):
    """A browser test whose Chromium or Playwright driver stops answering fails after
    BROWSER_LIMIT_S instead of hanging CI, and what a browser test leaves running is killed at its
    end (tests/browser_watchdog.py: what was seen, and how a stuck reap is let through)."""
    if request.node.get_closest_marker("browser") is None:
        yield
        return
    from browser_watchdog import BrowserWatchdog

    dog = BrowserWatchdog(BROWSER_LIMIT_S).start()
    try:
        yield
    finally:
        dog.stop()


@pytest.fixture(autouse=True)
def _no_real_time_left_behind():
    """A test that leaves the test process real-time (SVT-AV1 makes its caller SCHED_FIFO 99 as
    root) fails here, and the policy is put back: a real-time pytest makes every later Chromium
    real-time, and on two cores that hung the browser tests (core/datasets/lerobot_write.py)."""
    if not hasattr(os, "sched_getscheduler"):
        yield
        return
    before = (os.sched_getscheduler(0), os.sched_getparam(0))
    yield
    after = (os.sched_getscheduler(0), os.sched_getparam(0))
    if after != before:
        os.sched_setscheduler(0, *before)
        pytest.fail(f"the test left the process's scheduling policy {after[0]} (priority "
                    f"{after[1].sched_priority}), was {before[0]}", pytrace=False)


@pytest.fixture(scope="module")
def one_torch_thread():
    """Tiny models gain nothing from threads, and on a busy CI machine oversubscription costs 10x.
    Modules with tiny diffusers / transformers models use it: ``pytestmark = usefixtures(...)``."""
    import torch
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture
def artifacts_dir() -> Path:
    ARTIFACTS.mkdir(exist_ok=True)
    return ARTIFACTS


@pytest.fixture
def screenshots_dir(tmp_path) -> Path:
    """Where browser tests save screenshots of each view for a person to look at:
    ``$ROBOART_SCREENSHOTS`` if set (kept), else the test's own tmp_path (pytest keeps the last runs)."""
    path = Path(os.environ["ROBOART_SCREENSHOTS"]) if os.environ.get("ROBOART_SCREENSHOTS") else tmp_path / "screenshots"
    path.mkdir(parents=True, exist_ok=True)
    print(f"screenshots: {path}")
    return path


# --- a small synthetic run (tests/dashboard/dash_synthetic.py), for the dashboard, CLI and probes ---
@pytest.fixture(scope="session")
def _synthetic_template(tmp_path_factory) -> Path:
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parent / "dashboard"))
    from dash_synthetic import make_synthetic_run

    root = tmp_path_factory.mktemp("template") / "run"
    make_synthetic_run(root).close()
    return root


@pytest.fixture
def synthetic_run(_synthetic_template, tmp_path):
    """A fresh copy of the synthetic run for each test (built once per session)."""
    import shutil

    from roboart.core.runstore import RunStore

    root = tmp_path / "run"
    shutil.copytree(_synthetic_template, root)
    store = RunStore.open(root)
    yield store
    store.close()


# --- one local Ray instance for every Ray test of the session (startup costs seconds) -----------
@pytest.fixture(scope="session")
def ray_local():
    """``ray.init(num_cpus=2)`` without a dashboard, shut down at the end of the session; skips where
    ray (the ``ray`` extra) is not installed. Its workers can import the test doubles of tests/core."""
    ray = pytest.importorskip("ray")
    import logging

    before = os.environ.get("PYTHONPATH")
    # the workers (started by this instance, with this environment) unpickle tests/core's doubles
    os.environ["PYTHONPATH"] = os.pathsep.join(p for p in (str(Path(__file__).resolve().parent / "core"), before) if p)
    try:
        ray.init(num_cpus=2, include_dashboard=False, logging_level=logging.WARNING)
    finally:
        if before is None:
            os.environ.pop("PYTHONPATH", None)
        else:
            os.environ["PYTHONPATH"] = before
    yield ray
    ray.shutdown()
