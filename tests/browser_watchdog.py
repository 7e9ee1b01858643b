"""The browser tests' watchdog (used by tests/conftest.py): a browser test cannot hang CI.

Seen on this kind of machine (kernel 6.18, two cores), four times on 2026-12-18: Chromium's zygote
sat in the kernel reaping a renderer (``wait4 -> release_task -> proc_invalidate_siblings_dcache ->
shrink_dcache_parent``) while the Playwright driver (node) spun on a core; the test's Python waited
on the driver forever, and reading /proc through psutil could block. The cause: the whole browser
ran SCHED_FIFO 99, inherited from a test process that SVT-AV1 had made real-time (fixed in
core/datasets/lerobot_write.py; tests/conftest.py fails a test that leaves the process real-time),
and a real-time task spinning in the kernel starves the ordinary task it waits for. Setting the
processes back to SCHED_OTHER (``chrt -o -p 0``) freed them at once. This watchdog stays as the
defence for whatever else can make a browser stop answering:

* it looks the test's driver and Chromium processes up every few seconds while /proc answers,
* when a Chromium process has been in ``shrink_dcache_parent`` for two looks in a row, stops the
  driver for a second (SIGSTOP, then SIGCONT), which let some of those reaps finish (the test then
  goes on), though not while the processes were real-time,
* after ``limit_s`` kills them all by pid and process group (Chromium is a session leader: its
  zygote and renderers are in its group) without reading /proc, so Playwright raises at once and
  the test fails instead of hanging; at the test's end it kills whatever the test left running.
"""
from __future__ import annotations

import os
import signal
import sys
import threading
import time

LOOK_S = 2.0  # between looks


def _stuck_in_dcache(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stack") as f:  # root only; False where it cannot be read
            return "shrink_dcache_parent" in f.read()
    except OSError:
        return False


class BrowserWatchdog:
    def __init__(self, limit_s: float) -> None:
        import psutil

        self.limit_s = float(limit_s)
        self.me = psutil.Process()
        self.known = {p.pid for p in self.me.children(recursive=True)}
        self.seen: dict[int, tuple[int, bool]] = {}  # pid -> (process group, is the Playwright driver)
        self.unstuck = 0  # times the driver was paused to let a stuck reap finish
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._watch, name="browser-watchdog", daemon=True)

    def start(self) -> "BrowserWatchdog":
        self._thread.start()
        return self

    def stop(self) -> None:
        self._done.set()
        self.look()
        self.kill(None)

    def look(self) -> None:
        import psutil

        for proc in self.me.children(recursive=True):
            try:
                if proc.pid in self.known or proc.pid in self.seen:
                    continue
                chromium = "chrom" in proc.name()
                if chromium or "playwright" in " ".join(proc.cmdline()):
                    self.seen[proc.pid] = (os.getpgid(proc.pid), not chromium)
            except (OSError, psutil.Error):
                pass

    def kill(self, why: str | None) -> None:
        groups = {g for g, _ in self.seen.values() if g not in (os.getpgrp(), 0)}
        for g in groups:
            try:
                os.killpg(g, signal.SIGKILL)
            except OSError:
                pass
        for pid in self.seen:
            try:
                os.kill(pid, signal.SIGKILL)
            except OSError:
                pass
        if self.seen and why:
            print(f"\nbrowser watchdog: killed {len(self.seen)} Chromium/Playwright process(es) and their "
                  f"{len(groups)} process group(s): {why}", file=sys.stderr, flush=True)

    def _unstick(self, strikes: dict[int, int]) -> None:
        """Pause the driver for a second when a Chromium process has been stuck reaping twice in a row."""
        for pid, (_, driver) in list(self.seen.items()):
            if not driver:
                strikes[pid] = strikes.get(pid, 0) + 1 if _stuck_in_dcache(pid) else 0
        if not any(n >= 2 for n in strikes.values()):
            return
        drivers = [pid for pid, (_, driver) in self.seen.items() if driver]
        for pid in drivers:
            try:
                os.kill(pid, signal.SIGSTOP)
            except OSError:
                pass
        time.sleep(1.0)
        for pid in drivers:
            try:
                os.kill(pid, signal.SIGCONT)
            except OSError:
                pass
        strikes.clear()
        self.unstuck += 1
        print(f"\nbrowser watchdog: a Chromium process was stuck reaping a child in the kernel; paused the "
              f"Playwright driver for 1 s ({self.unstuck} time(s) this test)", file=sys.stderr, flush=True)

    def _watch(self) -> None:
        deadline = time.monotonic() + self.limit_s
        strikes: dict[int, int] = {}
        while not self._done.wait(min(LOOK_S, max(0.0, deadline - time.monotonic()))):
            if time.monotonic() >= deadline:
                last = threading.Thread(target=self.look, daemon=True)  # may block on /proc: not waited for long
                last.start()
                last.join(5.0)
                self.kill(f"the test ran past {self.limit_s} s")
                return
            self.look()
            self._unstick(strikes)
