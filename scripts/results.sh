#!/usr/bin/env bash
# Every command whose output docs/results.md (and the README's three tables) quotes, and the
# tables themselves. Each step runs its commands, keeps their output under out/results/ (git
# ignores out/), and writes its tables between their markers in docs/results.md or README.md,
#     <!-- BEGIN results:STEP --> ... <!-- END results:STEP -->   (or results:STEP/PART),
# under a line saying when and on what CPU they were measured. Only the text between markers
# changes (scripts/results.py splice); the prose around them is written by hand. A table whose
# command fails is left as it was, and the script stops there. The binary is looked for under
# $CARGO_TARGET_DIR when that is set.
#
#     scripts/results.sh                  every step, in order (not timed: longer than the 20
#                                         minutes of readme-numbers.sh, which ran fewer)
#     scripts/results.sh STEP...          those steps only: scripts/results.sh fountain-phases
#     scripts/results.sh --list           the steps
#
# `parity` reads the outputs of `demo` and `fountain-large`, so run it after them (or alone,
# once they have run). Run on an otherwise idle machine: the tables are timings.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
slod=${CARGO_TARGET_DIR:-target}/release/slod
o=out/results
results=docs/results.md
readme=README.md

steps=(demo galaxy-10k galaxy-100k galaxy-100k-theta fountain-large parity fountain-phases fountain-layout
    fountain-auto cones-auto storm-large governor fountain-budget fountain-view galaxy-view
    cones fountain-extent near-field galaxy-ablation galaxy-models galaxy-heavy tidal-cost
    galaxy-1m opening-angle bench-gravity snapshot-formats)

R() { python3 scripts/results.py "$@"; }

measured() {
    local cpu
    cpu=$(lscpu 2>/dev/null | sed -n 's/^Model name: *//p' | head -1)
    echo "_Measured $(date +%F) by \`scripts/results.sh $1\`: ${cpu:-unknown CPU}, $(nproc) CPUs._"
}

# put MARKER FILE CMD...: CMD's output, under the line `measured` writes, replaces what lies
# between MARKER's two comments in FILE; if CMD fails, FILE is left as it was.
put() {
    local name=$1 file=$2 tmp
    shift 2
    tmp=$(mktemp)
    if ! { measured "${name%%/*}" && echo && "$@"; } > "$tmp"; then
        rm -f "$tmp"
        echo "results.sh: $name not written: '$*' failed" >&2
        return 1
    fi
    R splice "$name" "$tmp" "$file"
    rm -f "$tmp"
    echo "results.sh: wrote $name in $file"
}

# The first markdown table `slod compare` prints (every row), and its per-item costs table.
main_table="| setting | mean cluster size | step ms mean |"
short=setting,size,mean,p99,speedup,speedup-median,speedup-extraction,density

# The demo: the every-setting tables of the three scenes, the README's galaxy table, and
# docs/demo's pictures.
step_demo() {
    $slod demo --out "$o/demo" | tee "$o/demo.txt"
    for scene in fountain galaxy; do
        cp "$o/demo/$scene/"*.png "docs/demo/$scene/"
    done
    put demo/fountain "$results" R table "$o/demo.txt" 0 "$main_table"
    put demo/storm "$results" R table "$o/demo.txt" 1 "$main_table"
    put demo/galaxy "$results" R table "$o/demo.txt" 2 "$main_table"
    put demo/galaxy-readme "$readme" R columns "$o/demo/galaxy/report.json" \
        setting,size,speedup,density,energy
}

# The galaxy side by side at 10,000 and 100,000 stars.
step_galaxy_10k() {
    $slod compare galaxy --stars 10000 --seconds 2 --out "$o/galaxy-10k" | tee "$o/galaxy-10k.txt"
    put galaxy-10k "$results" R table "$o/galaxy-10k.txt" 0
}
step_galaxy_100k() {
    $slod compare galaxy --stars 100000 --seconds 1 --out "$o/galaxy-100k" | tee "$o/galaxy-100k.txt"
    put galaxy-100k "$results" R table "$o/galaxy-100k.txt" 0
}
# SLOD's own walk at a coarser opening angle (the speed reference stays Barnes-Hut θ = 0.5).
step_galaxy_100k_theta() {
    $slod compare galaxy --stars 100000 --seconds 1 --sizes 64,128,256 --slod-theta 0.9 \
        --out "$o/galaxy-100k-theta" | tee "$o/galaxy-100k-theta.txt"
    put galaxy-100k-theta "$results" R table "$o/galaxy-100k-theta.txt" 0
}

# The fountain at large scale, and the README's fountain table.
step_fountain_large() {
    $slod compare fountain --scale large --sizes 8,16,32,64 --seconds 15 --out "$o/fountain-large" |
        tee "$o/fountain-large.txt"
    put fountain-large "$results" R table "$o/fountain-large.txt" 0
    put fountain-large/costs "$results" R table "$o/fountain-large.txt" 1
    put fountain-large/readme "$readme" R columns "$o/fountain-large/report.json" \
        setting,size,speedup,speedup-extraction,density
}

# Fig. 5 against ours: from the demo's fountain and galaxy and the large fountain.
step_parity() {
    put parity "$results" R parity "$o/demo/fountain/report.json" "$o/demo/galaxy/report.json" \
        "$o/fountain-large/report.json"
}

# Where a fountain step's time goes: steady-state medians (last 3 s), per phase and per item,
# both motion models, both scales, against the baseline. The SLOD runs are fixed-size
# (--no-auto: `auto` mode, added after the first of these runs, would otherwise decide).
step_fountain_phases() {
    for scale in paper large; do
        for args in "--no-slod" "--no-auto --model rigid --max-cluster 8" \
            "--no-auto --model rigid --max-cluster 32" "--no-auto --model linear --max-cluster 8" \
            "--no-auto --model linear --max-cluster 32"; do
            echo "== slod run fountain --scale $scale --seconds 15 $args"
            # shellcheck disable=SC2086
            $slod run fountain --scale $scale --seconds 15 $args | tail -1
        done
    done | tee "$o/fountain-phases.txt"
    put fountain-phases "$results" R runs "$o/fountain-phases.txt"
}

# The fountain's layout choices, measured (large scale, rigid, max cluster 32): the grid cell
# edge in breadths, and the emitter ROI's cluster size (4 as at paper scale, or the default).
step_fountain_layout() {
    for args in "--cell-breadths 1" "--cell-breadths 2" "--cell-breadths 4" "--cell-breadths 8" \
        "--cell-breadths 16" "--emitter-max-cluster 4"; do
        echo "== slod run fountain --scale large --seconds 15 --model rigid --max-cluster 32 --no-auto $args"
        # shellcheck disable=SC2086
        $slod run fountain --scale large --seconds 15 --model rigid --max-cluster 32 --no-auto $args | tail -1
    done | tee "$o/fountain-layout.txt"
    put fountain-layout "$results" R runs "$o/fountain-layout.txt"
}

# Loose particles and `auto` mode: the paper-scale fountain and the cones, every size.
step_fountain_auto() {
    $slod compare fountain --scale paper --sizes 8,16,32,64 --seconds 15 --out "$o/fountain-auto" |
        tee "$o/fountain-auto.txt"
    put fountain-auto "$results" R columns "$o/fountain-auto/report.json" "$short"
}
step_cones_auto() {
    $slod compare cones --sizes 16,32,64 --seconds 10 --out "$o/cones-auto" | tee "$o/cones-auto.txt"
    put cones-auto "$results" R columns "$o/cones-auto/report.json" "$short"
}

# The storm at large scale, its per-item costs, and the README's storm table.
step_storm_large() {
    $slod compare storm --scale large --sizes 8,16,32,64 --seconds 10 --out "$o/storm-large" |
        tee "$o/storm-large.txt"
    put storm-large "$results" R columns "$o/storm-large/report.json" \
        setting,size,mean,p99,speedup,speedup-median,speedup-extraction,position,density
    put storm-large/costs "$results" R columns "$o/storm-large/report.json" \
        setting,birth,death,relocation,cluster-step,extraction \
        "no-slod,slod rigid 32,slod rigid 64,slod linear 32,slod linear 64"
    put storm-large/readme "$readme" R columns "$o/storm-large/report.json" \
        setting,size,speedup,speedup-extraction,density
}

# The governor (§5.2) on the large fountain: the budget is 40 % of the no-SLOD mean step over
# the last 3 s of 15; both policies, both motion models, and a budget at 60 %.
step_governor() {
    local base
    base=$($slod run fountain --scale large --seconds 15 --no-slod | grep '^last' |
        sed -E 's/^last [0-9]+ steps, step ms: mean ([0-9.]+),.*/\1/')
    {
        echo "no-SLOD mean step $base ms (last 3 s)"
        echo
        echo "| run | budget ms | frames within 1.1 B after 1 s | frames to settle after 5 s | after 10 s | background max cluster, last 3 s |"
        echo "|---|---|---|---|---|---|"
        for pct in 40 60; do
            b=$(python3 -c "print(round($base * $pct / 100, 3))")
            for model in rigid linear; do
                for g in model paper; do
                    $slod run fountain --scale large --seconds 15 --model $model --budget-ms "$b" \
                        --governor $g --json "$o/governor-$model-$g-$pct.json" > /dev/null
                    python3 scripts/governor-summary.py "$o/governor-$model-$g-$pct.json" \
                        "$model, $g, $pct % of no-SLOD"
                done
            done
        done
    } | tee "$o/governor.txt"
    put governor "$results" cat "$o/governor.txt"
}

# Fig. 8 where it means something (issue 17): the large fountain, B = 60 % of the no-SLOD mean
# step measured just before, so that no-SLOD misses the budget; the usual rows at k = 32 plus
# SLOD under each governor and model. The picture goes to docs/governor/; the prose quotes the
# governed rows' lines of the output.
step_fountain_budget() {
    mkdir -p docs/governor
    local base b
    base=$($slod run fountain --scale large --seconds 15 --no-slod | grep '^last' |
        sed -E 's/^last [0-9]+ steps, step ms: mean ([0-9.]+),.*/\1/')
    b=$(python3 -c "print(round($base * 0.6, 3))")
    echo "no-SLOD mean step $base ms (last 3 s); budget B = 60 % of it, $b ms" | tee "$o/fountain-budget.txt"
    $slod compare fountain --scale large --sizes 32 --seconds 15 --budget-ms "$b" \
        --out "$o/fountain-budget" | tee -a "$o/fountain-budget.txt"
    cp "$o/fountain-budget/governor.png" docs/governor/fountain-large-budget.png
}

# View ROIs (§4): an orbiting camera, every row measured in view; sizes down to 1 so that
# each slod-view row's fine setting (k/8) also runs as a uniform ROI.
step_fountain_view() {
    $slod compare fountain --camera orbit --sizes 1,2,4,8,16,32,64 --out "$o/fountain-view" |
        tee "$o/fountain-view.txt"
    put fountain-view "$results" R view "$o/fountain-view/report.json"
}

# The galaxy under a camera flying in (10,000 stars, 4 time units); the prose quotes it.
step_galaxy_view() {
    $slod compare galaxy --scale paper --seconds 4 --camera fly-in --out "$o/galaxy-view" | tee "$o/galaxy-view.txt"
}

# Colliders (§5.1, Fig. 7): the cones scene side by side, and 20 s at every k under both
# models (fixed-size: --no-auto) with the most particles found inside a collider in any frame
# (must be 0).
step_cones() {
    $slod compare cones --seconds 20 --out "$o/cones" | tee "$o/cones.txt"
    mkdir -p docs/cones
    cp "$o/cones/snapshots.png" docs/cones/snapshots.png
    put cones "$results" R cones "$o/cones/report.json"
    for model in rigid linear; do
        for k in 8 16 32 64; do
            $slod run cones --seconds 20 --no-auto --model $model --max-cluster $k --json "$o/cones-run.json" > /dev/null
            python3 -c "import json; f = json.load(open('$o/cones-run.json')); print('$model k=$k: max penetrations', max(x['penetrations'] for x in f), 'over', len(f), 'frames')"
        done
    done | tee "$o/cones-penetrations.txt"
}

# The linear model's split rules (paper scale); the prose quotes it.
step_fountain_extent() {
    $slod compare fountain --split-rule extent --out "$o/fountain-extent" | tee "$o/fountain-extent.txt"
}

# The galaxy's near field (issue 18): 10,000 stars at f = 3 (the default) and f = 2, and
# 100,000 stars.
step_near_field() {
    local cols=setting,size,mean,p99,speedup,density,energy
    $slod compare galaxy --stars 10000 --seconds 4 --sizes 1,8,16,32,64 --out "$o/near-field-3" |
        tee "$o/near-field-3.txt"
    put near-field/f3 "$results" R columns "$o/near-field-3/report.json" "$cols"
    $slod compare galaxy --stars 10000 --seconds 4 --sizes 1,8,16,32,64 --near-field 2 \
        --out "$o/near-field-2" | tee "$o/near-field-2.txt"
    local rows="barnes-hut θ=0.5"
    for model in rigid linear; do
        for k in 1 8 16 32 64; do rows+=",slod $model $k"; done
    done
    put near-field/f2 "$results" R columns "$o/near-field-2/report.json" "$cols" "$rows"
    $slod compare galaxy --stars 100000 --seconds 1 --sizes 1,16,64 --out "$o/near-field-100k" |
        tee "$o/near-field-100k.txt"
    put near-field/100k "$results" R columns "$o/near-field-100k/report.json" "$cols"
}

# Where the SLOD galaxy's error comes from (one run each).
step_galaxy_ablation() {
    for args in "--no-slod" "--max-cluster 1" "--max-cluster 1 --bypass" "--max-cluster 16" \
        "--max-cluster 16 --bypass" "--max-cluster 16 --breadth 0.4" "--max-cluster 16 --heavy-max-cluster 2" \
        "--max-cluster 16 --galaxy-cell-breadths 8"; do
        echo "== slod run galaxy --stars 10000 --seconds 2 --energy-every 2 $args"
        # shellcheck disable=SC2086
        $slod run galaxy --stars 10000 --seconds 2 --energy-every 2 $args | grep -E "^t=  2.00|^median"
    done | tee "$o/galaxy-ablation.txt"
    put galaxy-ablation "$results" R ablation "$o/galaxy-ablation.txt"
}

# Issue 9's galaxy: both motion models side by side (10,000 stars, 4 time units), energy and
# Lagrangian radii once a time unit.
step_galaxy_models() {
    $slod compare galaxy --stars 10000 --seconds 4 --out "$o/galaxy-models" | tee "$o/galaxy-models.txt"
    galaxy_models_text() {
        R table "$o/galaxy-models.txt" 0
        echo
        echo '```'
        sed -n '/^energy drift and half-mass radius once a time unit:/,/^wrote /p' "$o/galaxy-models.txt" | sed '$d'
        echo '```'
    }
    put galaxy-models "$results" galaxy_models_text
}

# The heavy band's cluster size, both models, k = 32.
step_galaxy_heavy() {
    local pairs=()
    for h in 1 2 4 8; do
        echo "== slod compare galaxy --stars 10000 --seconds 4 --sizes 32 --heavy-max-cluster $h"
        $slod compare galaxy --stars 10000 --seconds 4 --sizes 32 --heavy-max-cluster "$h" \
            --out "$o/galaxy-heavy-$h" | grep -E "^\| slod|^\| subsample|θ=1 "
    done | tee "$o/galaxy-heavy.txt"
    for h in 1 2 4 8; do pairs+=("$h:$o/galaxy-heavy-$h/report.json"); done
    put galaxy-heavy "$results" R heavy "${pairs[@]}"
}

# What tidal tensors cost a Barnes-Hut interaction.
step_tidal_cost() {
    cargo run --release --example tidal_cost | tee "$o/tidal-cost.txt"
    put tidal-cost "$results" R table "$o/tidal-cost.txt" 0
}

# The 1,000,000-star galaxy; the prose quotes it.
step_galaxy_1m() {
    for args in "--max-cluster 64" "--max-cluster 256 --heavy-max-cluster 64 --breadth 0.25"; do
        echo "== slod run galaxy --scale large --seconds 0.3 --energy-every 0 $args"
        # shellcheck disable=SC2086
        $slod run galaxy --scale large --seconds 0.3 --energy-every 0 $args | tail -2
    done | tee "$o/galaxy-1m.txt"
}

# Barnes-Hut: opening angle and quadrupoles.
step_opening_angle() {
    cargo run --release --example opening_angle | tee "$o/opening-angle.txt"
    put opening-angle "$results" R table "$o/opening-angle.txt" 0
}

# The crates.io peers, 1 against 2 threads (criterion's output; the table in
# docs/results.md is assembled from it by hand).
step_bench_gravity() {
    cargo bench --bench gravity 2>&1 | tee "$o/bench-gravity.txt" | grep -E "^N =|^  |time:|^gravity"
}

# Snapshot payload formats on the large fountain.
step_snapshot_formats() {
    cargo run --release --example snapshot_formats | tee "$o/snapshot-formats.txt"
    put snapshot-formats "$results" R table "$o/snapshot-formats.txt" 0
}

if [[ ${1:-} == --list ]]; then
    printf '%s\n' "${steps[@]}"
    exit 0
fi
chosen=("$@")
if [[ ${#chosen[@]} -eq 0 ]]; then
    chosen=("${steps[@]}")
fi
for s in "${chosen[@]}"; do
    if ! declare -F "step_${s//-/_}" > /dev/null; then
        echo "results.sh: no step '$s'; the steps are: ${steps[*]}" >&2
        exit 2
    fi
done
cargo build --release
mkdir -p "$o"
for s in "${chosen[@]}"; do
    echo "== results.sh: $s" >&2
    "step_${s//-/_}"
done
