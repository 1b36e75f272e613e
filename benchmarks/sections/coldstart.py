"""Section `coldstart`: `python -m jaxsnake.cli demo` in a new process, compilation
included."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from benchmarks._util import log


def run(cfg, results, cache):
    if importlib.util.find_spec("jaxsnake.commands.demo") is None:
        results["coldstart"] = {"skipped": "jaxsnake.commands.demo does not exist"}
        log("    skipped: no `jaxsnake demo` command")
        return
    runs = []
    for _ in range(cfg["coldstart_repeats"]):
        with tempfile.TemporaryDirectory() as directory:
            command = [sys.executable, "-m", "jaxsnake.cli", "demo", "--out", directory]
            t = time.perf_counter()
            proc = subprocess.run(command, capture_output=True, text=True, timeout=600)
            elapsed = time.perf_counter() - t
            written = sorted(os.listdir(directory))
        if proc.returncode != 0:
            results["coldstart"] = {
                "failed": f"exit code {proc.returncode}",
                "stderr_tail": proc.stderr[-2000:],
            }
            log(f"    `jaxsnake demo` failed with exit code {proc.returncode}")
            return
        runs.append(elapsed)
    out = {
        "command": "python -m jaxsnake.cli demo --out TMPDIR",
        "wall_s": runs,
        "wall_median_s": float(np.median(runs)),
        "target_s": 20.0,
        "met": bool(np.median(runs) < 20.0),
        "files_written": written,
    }
    log(f"    `jaxsnake demo`: {out['wall_median_s']:.1f} s (new process, compile included)")
    results["coldstart"] = out
