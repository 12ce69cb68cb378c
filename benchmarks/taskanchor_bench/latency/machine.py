"""Where and when a run happened: the machine, the software, the commit, the load."""

from __future__ import annotations

import datetime
import os
import platform
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

REPOSITORY = Path(__file__).resolve().parents[3]


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo (the platform's processor string elsewhere)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _git(*args: str) -> str | None:
    try:
        done = subprocess.run(
            ["git", "-C", str(REPOSITORY), *args], capture_output=True, text=True, timeout=10
        )
    except (OSError, subprocess.TimeoutExpired):
        return None
    return done.stdout.strip() if done.returncode == 0 else None


def git_state() -> dict[str, Any]:
    """The commit the code was run at, and whether the working tree had changes on top."""
    status = _git("status", "--porcelain", "--untracked-files=no")
    return {
        "commit": _git("rev-parse", "HEAD"),
        "dirty": bool(status) if status is not None else None,
    }


def machine(device: str, threads: int) -> dict[str, Any]:
    info: dict[str, Any] = {
        "cpu_model": cpu_model(),
        "cores": os.cpu_count(),
        "cores_available": len(os.sched_getaffinity(0)),
        "torch_threads": threads,
        "torch": torch.__version__,
        "float32_matmul_precision": torch.get_float32_matmul_precision(),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "device": device,
        "load_average_1m_at_start": os.getloadavg()[0],
    }
    if device.startswith("cuda"):
        info["gpu"] = torch.cuda.get_device_name(torch.device(device))
    return info


def now_utc() -> str:
    return datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")


def _busy_cpu_s() -> float | None:
    """CPU-seconds the whole machine has spent busy since boot (/proc/stat)."""
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()[1:]
    except OSError:
        return None
    user, nice, system, _idle, _iowait, irq, softirq = (int(v) for v in fields[:7])
    return (user + nice + system + irq + softirq) / os.sysconf("SC_CLK_TCK")


def _own_cpu_s() -> float:
    """CPU-seconds of this process and of its children that have been waited for."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


@dataclass(frozen=True)
class CpuAccount:
    """How busy the machine was over a stretch of time, and how much of that was not us.

    Started before the run and read after it, when every server child has been waited for,
    so `others_cpu_s` is the CPU time of other users' processes during the run.
    """

    wall: float
    busy: float | None
    own: float

    @classmethod
    def start(cls) -> CpuAccount:
        return cls(time.perf_counter(), _busy_cpu_s(), _own_cpu_s())

    def read(self) -> dict[str, float | None]:
        wall = time.perf_counter() - self.wall
        busy = _busy_cpu_s()
        own = _own_cpu_s() - self.own
        others = None if busy is None or self.busy is None else busy - self.busy - own
        cores = os.cpu_count() or 1
        return {
            "wall_s": wall,
            "own_cpu_s": own,
            "others_cpu_s": others,
            "others_share_of_machine": None
            if others is None
            else max(0.0, others) / (wall * cores),
        }
