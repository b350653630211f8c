"""A measured server process: its CPU time from /proc, and waiting until it is idle."""

from __future__ import annotations

import os
import time
from pathlib import Path


def cpu_seconds(pid: int) -> float:
    """User + system CPU of a process so far (all its threads; fields 14 and 15 of
    /proc/PID/stat)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def wait_until_idle(pid: int, *, window_s: float = 0.5, timeout_s: float = 120.0) -> None:
    """Wait until the server has finished starting up: its CPU stays near zero for a window.

    ``hcbench serve`` imports the statistics stack in a thread beside startup (several CPU
    seconds); measured too early, that import lands on the first measurements as CPU and as
    latency.
    """
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        before = cpu_seconds(pid)
        time.sleep(window_s)
        if cpu_seconds(pid) - before < 0.05 * window_s:
            return
    raise AssertionError(f"server {pid} still busy after {timeout_s} s")
