"""The figure worker process (dashboard/plots.py) exits with the dashboard that started it."""
import signal
import subprocess
import sys
import time

from roboart.core.execution import process_alive

KILLED_DASHBOARD = """
import os, signal
from roboart.dashboard import plots
assert plots.start_worker()
print(plots._worker.submit(os.getpid).result(), flush=True)
os.kill(os.getpid(), signal.SIGKILL)
"""


def test_a_killed_dashboard_leaves_no_figure_process_behind():
    child = subprocess.run([sys.executable, "-c", KILLED_DASHBOARD], capture_output=True, text=True, timeout=120)
    assert child.returncode == -signal.SIGKILL, child.stderr[-2000:]
    pid = int(child.stdout.split()[0])
    deadline = time.time() + 10
    while process_alive(pid) and time.time() < deadline:
        time.sleep(0.1)
    assert not process_alive(pid)
