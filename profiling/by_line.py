#!/usr/bin/env python3
"""Samples of a `perf record` (no call graph needed) by source line, inlined frames resolved.

The hot loops here are monomorphised closures inside `dynamics::with_avx2` (or `vectorised`),
so perf names most samples `with_avx2`; this script maps every sampled address of the binary
through `addr2line -i` and counts each sample under its innermost source line in the crate,
with the outermost one beside it (where the inlined chain entered, past `with_avx2`).

    perf record -e cpu-clock -F 2999 -o profiling/out/perf.data -- target/release/slod run ...
    profiling/by_line.py profiling/out/perf.data [target/release/slod] [--top 40]

The runtime addresses are turned into the binary's by the mapping perf recorded for it (the
MMAP2 line of the same perf file: base and page offset), never a constant: a rebuild moves the
text segment, and a stale offset attributes the samples to the wrong functions.
"""
import collections
import re
import subprocess
import sys


def main():
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    top = 40
    if "--top" in sys.argv:
        top = int(sys.argv[sys.argv.index("--top") + 1])
        args = [a for a in args if a != str(top)]
    data = args[0]
    binary = args[1] if len(args) > 1 else "target/release/slod"
    mmaps = subprocess.run(
        ["perf", "script", "-i", data, "--show-mmap-events"], capture_output=True, text=True
    ).stdout
    m = re.search(r"\[0x([0-9a-f]+)\(0x[0-9a-f]+\) @ 0x([0-9a-f]+) [^\]]*\]: r-xp (\S+)", mmaps)
    if not m:
        sys.exit("by_line.py: no executable mapping in " + data)
    base, pgoff, path = int(m.group(1), 16), int(m.group(2), 16), m.group(3)
    # vaddr = file offset + (segment vaddr - segment offset), read from the program headers.
    headers = subprocess.run(["readelf", "-lW", binary], capture_output=True, text=True).stdout
    shift = 0
    for line in headers.splitlines():
        f = line.split()
        if len(f) > 6 and f[0] == "LOAD" and "E" in f[6:-1]:
            shift = int(f[2], 16) - int(f[1], 16)
    samples = subprocess.run(
        ["perf", "script", "-G", "-i", data, "-F", "ip,dso"], capture_output=True, text=True
    ).stdout.splitlines()
    counts, total, elsewhere = collections.Counter(), 0, collections.Counter()
    for line in samples:
        f = line.split()
        if not f:
            continue
        total += 1
        if path in line:
            counts[int(f[0], 16) - base + pgoff + shift] += 1
        else:
            elsewhere[f[-1]] += 1
    addrs = list(counts)
    out = subprocess.run(
        ["addr2line", "-i", "-f", "-C", "-a", "-e", binary] + ["0x%x" % a for a in addrs],
        capture_output=True,
        text=True,
    ).stdout.splitlines()
    chains, cur = {}, None
    for line in out:
        if line.startswith("0x"):
            cur = int(line, 16)
            chains[cur] = []
        else:
            chains[cur].append(line)
    by = collections.Counter()
    for a, n in counts.items():
        ch = chains.get(a, [])
        lines = [
            ch[i + 1].split("/src/")[-1]
            for i in range(0, len(ch) - 1, 2)
            if "/src/" in ch[i + 1] and not ch[i + 1].startswith("/rustc/") and "/.cargo/" not in ch[i + 1]
        ]
        # The outermost frame past the AVX2 dispatch wrapper (`dynamics::with_avx2`), which
        # every vectorised closure is entered through.
        outer = [x for x in lines if not x.startswith("dynamics/mod.rs")] or lines
        by[f"{lines[0]}  <  {outer[-1]}" if lines else (ch[0] if ch else "?")] += n
    print(f"{total} samples, {sum(counts.values()) * 100 / max(total, 1):.1f} % in {binary}")
    for k, n in by.most_common(top):
        print(f"{n * 100 / total:5.1f}%  {k}")
    for k, n in elsewhere.most_common(5):
        print(f"{n * 100 / total:5.1f}%  (outside) {k}")


if __name__ == "__main__":
    main()
