#!/usr/bin/env python3
"""Summarises a governed `slod run fountain --json` file: frames within 1.1 B after the first
second, frames to settle after each stream starts (5 s, 10 s: until the median of the next 15
frames is within 1.1 B; a median, because on a shared machine single frames spike by 20 % or
more whatever the settings), and the background size's range over the last 3 s. Usage: governor-summary.py FILE [LABEL]"""
import json
import sys

frames = json.load(open(sys.argv[1]))
label = sys.argv[2] if len(sys.argv) > 2 else sys.argv[1]
b = frames[0]["budget_ms"]
t = [f["frame_ms"] for f in frames]
after = [f for f in frames if f["time"] > 1.0]
within = sum(1 for f in after if f["frame_ms"] <= 1.1 * b) / len(after)


def settle(start_s):
    i0 = next(i for i, f in enumerate(frames) if f["time"] >= start_s)
    for i in range(i0, len(frames) - 15):
        if sorted(t[i:i + 15])[7] <= 1.1 * b:
            return i - i0
    return "never"


end = frames[-1]["time"]
ks = [f["max_cluster"] for f in frames if f["time"] > end - 3.0]
print(f"| {label} | {b:.3f} | {100 * within:.1f} % | {settle(5.0)} | {settle(10.0)} | "
      f"{min(ks)}..{max(ks)} |")
