#!/usr/bin/env python3
"""Self time by function from a pprof/inferno flamegraph SVG (profiling/flamegraph.sh's output):
each frame's samples minus its children's, summed by name. Usage: self_time.py FILE.svg [N]
[--inclusive]. --inclusive sums each name's own frames instead (a recursive name counts once
per stack level, so use it for leaf-ish names)."""
import html
import re
import sys

args = [a for a in sys.argv[1:] if not a.startswith("--")]
inclusive = "--inclusive" in sys.argv
svg = open(args[0]).read()
top = int(args[1]) if len(args) > 1 else 40
pat = re.compile(r'<g><title>(.*?) \([\d,]+ samples?, [\d.]+%\)</title><rect [^>]*?y="([\d.]+)"'
                 r'[^>]*?fg:x="(\d+)" fg:w="(\d+)"')
frames = [(html.unescape(n), float(y), int(x), int(w)) for n, y, x, w in pat.findall(svg)]
by_y = {}
for f in frames:
    by_y.setdefault(f[1], []).append(f)
ys = sorted(by_y)
step = min(b - a for a, b in zip(ys, ys[1:])) if len(ys) > 1 else 16
total = sum(f[3] for f in by_y[max(ys)]) if ys else 0
agg = {}
for name, y, x, w in frames:
    if inclusive:
        agg[name] = agg.get(name, 0) + w
        continue
    kids = sum(k[3] for k in by_y.get(y - step, []) if x <= k[2] < x + w)
    agg[name] = agg.get(name, 0) + w - kids
for name, v in sorted(agg.items(), key=lambda kv: -kv[1])[:top]:
    print(f"{v:7d} {100 * v / max(total, 1):5.1f}%  {name[:160]}")
