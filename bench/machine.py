"""What machine a benchmark ran on, printed beside its figures."""

from __future__ import annotations

import os
import platform


def machine_line() -> str:
    cpu = ""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return (f"machine: {platform.node()} {platform.machine()} {os.cpu_count()} cores "
            f"{cpu or platform.processor()}; Python {platform.python_version()}")
