#!/usr/bin/env python3
"""Does hiding /proc/cpuinfo (systemd's ProcSubset=pid) slow or break onnxruntime?

Times a batch of four 256 px tiles through the shipped segmentation models (fp32, int8),
median of 7, in a fresh process with /proc/cpuinfo as it is and in one where it is
hidden (an empty file bound over it in a private mount namespace, as ProcSubset=pid
leaves it missing). Needs root (unshare -m); interleaves `--rounds` pairs.

    sudo python tools/bench_cpuinfo.py [--rounds 3]
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CHILD = """
import time, numpy as np, onnxruntime as ort
out = []
for name in ("segmentation.onnx", "segmentation_int8.onnx"):
    s = ort.InferenceSession(f"models/{name}", providers=["CPUExecutionProvider"])
    x = np.random.default_rng(0).standard_normal((4, 3, 256, 256)).astype(np.float32)
    s.run(None, {"image": x})
    ts = []
    for _ in range(7):
        t = time.perf_counter(); s.run(None, {"image": x}); ts.append(time.perf_counter() - t)
    out.append(sorted(ts)[3] * 1000)
print(*out)
"""


def run(hidden: bool) -> tuple[float, float] | str:
    python = [sys.executable, "-c", CHILD]
    if hidden:
        inner = "mount --bind /dev/null /proc/cpuinfo && exec " + " ".join(
            f"'{a}'" for a in python)
        command = ["unshare", "-m", "sh", "-c", inner]
    else:
        command = python
    proc = subprocess.run(command, cwd=ROOT, capture_output=True, text=True)
    if proc.returncode != 0:
        return (proc.stderr.strip().splitlines() or ["failed"])[-1]
    fp32, int8 = (float(v) for v in proc.stdout.split())
    return fp32, int8


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    if os.geteuid() != 0 or shutil.which("unshare") is None:
        sys.exit("bench_cpuinfo: needs root and unshare (util-linux) to hide /proc/cpuinfo")
    print(f"{os.cpu_count()} CPUs; ms per batch of four 256 px tiles (median of 7)")
    for k in range(args.rounds):
        for hidden in (False, True):
            r = run(hidden)
            label = "hidden " if hidden else "visible"
            print(f"round {k + 1}, /proc/cpuinfo {label}: " +
                  (f"fp32 {r[0]:.0f} ms, int8 {r[1]:.0f} ms" if isinstance(r, tuple)
                   else f"failed: {r}"), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
