"""The machine a benchmark ran on, as its reports name it."""

from __future__ import annotations

import os
import platform


def machine_description() -> str:
    """The CPU model, its logical CPUs and the OS, e.g. for a report's first line."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return f"{cpu}, {os.cpu_count()} logical CPUs, {platform.system()} {platform.release()}"
