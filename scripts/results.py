#!/usr/bin/env python3
"""The tables of docs/results.md (and the README's three), written from what `slod` printed or
wrote, and spliced between their markers. `scripts/results.sh` calls it; each subcommand prints
a table on stdout, except `splice`, which writes a file.

    results.py splice NAME CONTENT FILE   replace what lies between the lines
                                          <!-- BEGIN results:NAME --> and <!-- END results:NAME -->
                                          in FILE by CONTENT's text; nothing else changes
    results.py table TXT N [PREFIX]       the N-th (from 0) markdown table in TXT, verbatim (only
                                          tables whose header line starts with PREFIX count)
    results.py columns REPORT COLS [ROWS] some columns of a report.json's rows (COLS and ROWS:
                                          comma-separated; ROWS: labels, default every row)
    results.py runs TXT                   `slod run fountain` lines ("== ARGS", then the
                                          "median of the last N steps" line): a row each
    results.py ablation TXT               `slod run galaxy` lines ("== ARGS", "t= ...", "median
                                          step ..."): a row each
    results.py parity DEMO_FOUNTAIN DEMO_GALAXY LARGE_FOUNTAIN   the Fig. 5 table (report.json)
    results.py view REPORT                the fountain under an orbiting camera, by k
    results.py cones REPORT               the cones scene, a row per setting and model
    results.py heavy H:REPORT...          the galaxy's heavy band clustered at H, k = 32

Numbers are formatted as `slod` formats them (Rust's `{:.2e}` is 1.06e-2, not 1.06e-02)."""
import json
import re
import sys


def e2(x):
    """Rust's `{:.2e}`."""
    m, e = f"{x:.2e}".split("e")
    return f"{m}e{int(e)}"


def fixed(p):
    return lambda x: f"{x:.{p}f}"


def opt(fmt, x):
    return "-" if x is None else fmt(x)


def label(r):
    """Row::label (src/report/mod.rs)."""
    method, k, theta, model = r["method"], r.get("max_cluster"), r.get("theta"), r.get("model")
    if method == "slod" and k is not None:
        return f"slod {model} {k}" if model else f"slod {k}"
    if method in ("slod-auto", "slod-view") and k is not None:
        return f"{method} {model or '?'} {k}"
    if method == "slod-governed":
        return f"slod {model or '?'} governed ({r.get('governor') or '?'})"
    if method == "subsample" and k is not None:
        return f"subsample {k}"
    if method == "barnes-hut" and theta is not None:
        return f"barnes-hut θ={theta:g}"
    return method


# Column key: (header, how a row gives it).
COLUMNS = {
    "setting": ("setting", label),
    "size": ("mean cluster size", lambda r: f"{r['mean_cluster_size']:.1f}"),
    "mean": ("step ms mean", lambda r: f"{r['step_ms_mean']:.3f}"),
    "median": ("step ms median", lambda r: f"{r['step_ms_median']:.3f}"),
    "p99": ("step ms p99", lambda r: f"{r['step_ms_p99']:.3f}"),
    "speedup": ("speed-up (mean)", lambda r: opt(fixed(2), r.get("speedup"))),
    "speedup-median": ("speed-up (median)", lambda r: opt(fixed(2), r.get("speedup_median"))),
    "speedup-extraction": (
        "speed-up incl. extraction (mean)",
        lambda r: opt(fixed(2), r.get("speedup_with_extraction")),
    ),
    "position": ("position error", lambda r: opt(e2, r.get("position_error"))),
    "density": ("density error", lambda r: opt(fixed(3), r.get("density_error"))),
    "energy": ("energy drift", lambda r: opt(e2, r.get("energy_drift"))),
    "birth": ("ns a birth", lambda r: opt(fixed(1), r.get("ns_per_birth"))),
    "death": ("ns a death", lambda r: opt(fixed(1), r.get("ns_per_death"))),
    "relocation": ("ns a relocation", lambda r: opt(fixed(1), r.get("ns_per_relocation"))),
    "cluster-step": ("ns a cluster step", lambda r: opt(fixed(1), r.get("ns_per_cluster_step"))),
    "extraction": (
        "extraction ns a particle",
        lambda r: opt(fixed(1), r.get("extract_ns_per_particle")),
    ),
}


def markdown(header, rows):
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(out)


def rows_of(path):
    with open(path) as f:
        return json.load(f)["rows"]


def by_label(path):
    return {label(r): r for r in rows_of(path)}


def splice(name, content, target):
    begin, end = f"<!-- BEGIN results:{name} -->", f"<!-- END results:{name} -->"
    with open(target) as f:
        lines = f.read().split("\n")
    starts = [i for i, line in enumerate(lines) if line.strip() == begin]
    ends = [i for i, line in enumerate(lines) if line.strip() == end]
    if len(starts) != 1 or len(ends) != 1 or ends[0] < starts[0]:
        sys.exit(f"results.py: {target} needs exactly one {begin} followed by one {end}")
    with open(content) as f:
        text = f.read().strip("\n").split("\n")
    lines[starts[0] + 1:ends[0]] = text
    with open(target, "w") as f:
        f.write("\n".join(lines))


def table(path, n, prefix=""):
    with open(path) as f:
        lines = f.read().split("\n")
    tables, current = [], []
    for line in lines + [""]:
        if line.startswith("|"):
            current.append(line)
        elif current:
            if current[0].startswith(prefix):
                tables.append(current)
            current = []
    if n >= len(tables):
        sys.exit(f"results.py: {path} has {len(tables)} tables starting with {prefix!r}, not {n + 1}")
    return "\n".join(tables[n])


def columns(path, cols, only=None):
    rows = rows_of(path)
    if only:
        have = {label(r): r for r in rows}
        missing = [name for name in only if name not in have]
        if missing:
            sys.exit(f"results.py: {path} has no row {missing}")
        rows = [have[name] for name in only]
    return markdown([COLUMNS[c][0] for c in cols], [[COLUMNS[c][1](r) for c in cols] for r in rows])


def args_of(line):
    """`== slod run SCENE ARGS` without the scene and `--seconds S`, in backticks."""
    args = re.sub(r"^== slod run \S+ ", "", line.strip())
    return "`" + re.sub(r"\s*--seconds \S+", "", args).strip() + "`"


PHASES = re.compile(
    r"median of the last \d+ steps: step (\S+) ms \(spawn (\S+), dynamics (\S+), cull (\S+), "
    r"relocation (\S+)\), extraction (\S+) ms; \S+ particles in (\S+) bodies; "
    r"births (\S+) \((\S+) ns each\), deaths (\S+) \((\S+) ns\), relocations (\S+) \((\S+) ns\), "
    r"(\S+) ns a body"
)


def runs(path):
    header = ["run", "step ms", "spawn", "dynamics", "cull", "relocation", "extraction ms",
              "bodies", "births (ns each)", "deaths (ns each)", "relocations (ns each)",
              "ns a body"]
    rows, run = [], None
    for line in open(path):
        if line.startswith("== "):
            run = args_of(line)
        elif (m := PHASES.search(line)) and run:
            g = m.groups()
            rows.append([run, *g[:7], f"{g[7]} ({g[8]})", f"{g[9]} ({g[10]})",
                         f"{g[11]} ({g[12]})", g[13]])
            run = None
    return markdown(header, rows)


def ablation(path):
    header = ["setting (`slod run galaxy --stars 10000 --seconds 2 --energy-every 2 ...`)",
              "median step ms", "energy drift at 2 time units"]
    rows, run, drift = [], None, "-"
    for line in open(path):
        if line.startswith("== "):
            args = re.sub(r"^== slod run galaxy .*?--energy-every \S+\s*", "", line.strip())
            run, drift = f"`{args}`", "-"
        elif line.startswith("t=") and (m := re.search(r"energy drift (\S+)", line)):
            drift = m.group(1)
        elif (m := re.match(r"median step (\S+) ms", line)) and run:
            rows.append([run, m.group(1), drift])
            run = None
    return markdown(header, rows)


def parity(fountain, galaxy, large):
    sizes = (8, 16, 32, 64)
    f, g, lf = by_label(fountain), by_label(galaxy), by_label(large)
    rows = [["paper, fountain"] + [f"{f[f'slod rigid {k}']['paper_speedup']:.2f}" for k in sizes]]
    for name, rep in (("fountain", f), ("large fountain", lf)):
        for model in ("rigid", "linear"):
            row = [rep[f"slod {model} {k}"] for k in sizes]
            rows.append([f"ours, {name}, {model} (speed-up, mean)"]
                        + [f"{r['speedup']:.2f}" for r in row])
            rows.append([f"ours, {name}, {model} (density error)"]
                        + [f"{r['density_error']:.3f}" for r in row])
    rows.append(["paper, N-body"] + [f"{g[f'slod rigid {k}']['paper_speedup']:.2f}" for k in sizes])
    direct = g["direct"]["step_ms_mean"]
    for model in ("rigid", "linear"):
        row = [g[f"slod {model} {k}"] for k in sizes]
        rows.append([f"ours, galaxy 10k, {model} (speed-up over our Barnes-Hut, mean)"]
                    + [f"{r['speedup']:.2f}" for r in row])
        if model == "rigid":
            rows.append([f"ours, galaxy 10k, {model} (speed-up over direct sum, mean)"]
                        + [f"{direct / r['step_ms_mean']:.0f}" for r in row])
        rows.append([f"ours, galaxy 10k, {model} (density error)"]
                    + [f"{r['density_error']:.3f}" for r in row])
        rows.append([f"ours, galaxy 10k, {model} (energy drift, 4 time units)"]
                    + [e2(r["energy_drift"]) for r in row])
    return markdown(["max cluster size", *map(str, sizes)], rows)


def view(path):
    rows = by_label(path)
    header = ["k", "uniform rigid: step ms / in view / popping px", "view rigid",
              "uniform rigid at k/8: step ms", "uniform linear: step ms / in view",
              "view linear", "uniform linear at k/8: step ms"]
    out = []
    ks = sorted(r["max_cluster"] for r in rows.values()
                if r["method"] == "slod-view" and r.get("model") == "rigid" and r["max_cluster"] >= 8)
    for k in ks:
        cells = [str(k)]
        for model in ("rigid", "linear"):
            for name in (f"slod {model} {k}", f"slod-view {model} {k}"):
                r = rows[name]
                cell = f"{r['step_ms_mean']:.3f} / {r['density_error_in_view']:.3f}"
                if model == "rigid":
                    cell += f" / {r['popping_px']:.2f}"
                cells.append(cell)
            fine = rows.get(f"slod {model} {k // 8}")
            cells.append("-" if fine is None else f"{fine['step_ms_mean']:.3f}")
        out.append(cells)
    return markdown(header, out)


def cones(path):
    rows = rows_of(path)
    colliders = [c["collider"] for r in rows for c in (r.get("collider_error") or [])]
    colliders = list(dict.fromkeys(colliders))
    groups = {}
    for r in rows:
        if r["method"] in ("no-slod", "direct"):
            continue
        name = r["method"] + (f" {r['model']}" if r.get("model") else "")
        groups.setdefault(name, []).append(r)

    def joined(values):
        return values[0] if len(set(values)) == 1 else " / ".join(values)

    out = []
    for name, members in groups.items():
        near = {c: [] for c in colliders}
        for r in members:
            errs = {c["collider"]: c["density_error"] for c in r.get("collider_error") or []}
            for c in colliders:
                near[c].append(opt(fixed(3), errs.get(c)))
        out.append([
            f"{name} " + " / ".join(str(r["max_cluster"]) for r in members),
            joined([opt(fixed(2), r.get("speedup")) for r in members]),
            joined([opt(fixed(3), r.get("density_error")) for r in members]),
            *[joined(near[c]) for c in colliders],
        ])
    header = ["setting", "speed-up over no-SLOD (mean)", "density error",
              *[f"near the {c}" for c in colliders]]
    return markdown(header, out)


def heavy(pairs):
    out = []
    for pair in pairs:
        h, path = pair.split(":", 1)
        rows = by_label(path)
        for model in ("rigid", "linear"):
            r = rows[f"slod {model} 32"]
            out.append([h, model, f"{r['mean_cluster_size']:.1f}", opt(fixed(2), r.get("speedup")),
                        opt(fixed(3), r.get("density_error")), opt(e2, r.get("energy_drift"))])
    header = ["heavy max cluster", "model", "mean cluster size", "speed-up (mean)",
              "density error", "energy drift"]
    return markdown(header, out)


def main(argv):
    if not argv:
        sys.exit(__doc__)
    cmd, args = argv[0], argv[1:]
    if cmd == "splice":
        splice(*args)
        return
    if cmd == "table":
        text = table(args[0], int(args[1]), *args[2:])
    elif cmd == "columns":
        only = args[2].split(",") if len(args) > 2 else None
        text = columns(args[0], args[1].split(","), only)
    elif cmd == "runs":
        text = runs(args[0])
    elif cmd == "ablation":
        text = ablation(args[0])
    elif cmd == "parity":
        text = parity(*args)
    elif cmd == "view":
        text = view(args[0])
    elif cmd == "cones":
        text = cones(args[0])
    elif cmd == "heavy":
        text = heavy(args)
    else:
        sys.exit(f"results.py: unknown subcommand {cmd!r}\n\n{__doc__}")
    print(text)


if __name__ == "__main__":
    main(sys.argv[1:])
