#!/usr/bin/env bash
# Every command whose output the README quotes, in one go (about 20 minutes on 2 cores).
# Outputs land in out/readme/ (git ignores out/). Run on an otherwise idle machine.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
cargo build --release
slod=target/release/slod
o=out/readme
mkdir -p "$o"

# The demo: paper parity table, every-setting tables, docs/demo pictures.
$slod demo --out "$o/demo" | tee "$o/demo.txt"
for scene in fountain galaxy; do
    cp "$o/demo/$scene/"*.png "docs/demo/$scene/"
done

# The galaxy side by side at 10,000 and 100,000 stars.
$slod compare galaxy --stars 10000 --seconds 2 --out "$o/galaxy-10k" | tee "$o/galaxy-10k.txt"
$slod compare galaxy --stars 100000 --seconds 1 --out "$o/galaxy-100k" | tee "$o/galaxy-100k.txt"

# The fountain at large scale.
$slod compare fountain --scale large --seconds 15 --out "$o/fountain-large" | tee "$o/fountain-large.txt"

# Where a fountain step's time goes: steady-state medians (last 3 s), per phase and per item,
# both motion models, both scales, against the baseline.
for scale in paper large; do
    for args in "--no-slod" "--model rigid --max-cluster 8" "--model rigid --max-cluster 32" \
        "--model linear --max-cluster 8" "--model linear --max-cluster 32"; do
        echo "== slod run fountain --scale $scale --seconds 15 $args"
        # shellcheck disable=SC2086
        $slod run fountain --scale $scale --seconds 15 $args | tail -1
    done
done | tee "$o/fountain-phases.txt"

# The fountain's layout choices, measured (large scale, rigid, max cluster 32): the grid cell
# edge in breadths, and the emitter ROI's cluster size (4 as at paper scale, or the default).
for args in "--cell-breadths 1" "--cell-breadths 2" "--cell-breadths 4" "--cell-breadths 8" \
    "--cell-breadths 16" "--emitter-max-cluster 4"; do
    echo "== slod run fountain --scale large --seconds 15 --model rigid --max-cluster 32 $args"
    # shellcheck disable=SC2086
    $slod run fountain --scale large --seconds 15 --model rigid --max-cluster 32 $args | tail -1
done | tee "$o/fountain-layout.txt"

# The governor (§5.2) on the large fountain: the budget is 40 % of the no-SLOD mean step at
# 15 s; both policies, both motion models, and a budget at 60 %.
base=$($slod run fountain --scale large --seconds 15 --no-slod | grep '^last' | sed -E 's/^last [0-9]+ steps, step ms: mean ([0-9.]+),.*/\1/')
{
    echo "no-SLOD mean step $base ms (last 3 s)"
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

# Fig. 8: the paper-scale fountain under a 30 fps budget (easy for this machine), and under
# 0.015 ms, tight enough that the governors have to work; the pictures go to docs/governor/.
mkdir -p docs/governor
for b in 33.3 0.015; do
    $slod compare fountain --budget-ms "$b" --out "$o/fountain-budget-$b" | tee "$o/fountain-budget-$b.txt"
    cp "$o/fountain-budget-$b/governor.png" "docs/governor/fountain-budget-$b.png"
done

# View ROIs (§4): an orbiting camera, every row measured in view; sizes down to 1 so that
# each slod-view row's fine setting (k/8) also runs as a uniform ROI.
$slod compare fountain --camera orbit --sizes 1,2,4,8,16,32,64 --out "$o/fountain-view" | tee "$o/fountain-view.txt"

# The galaxy under a camera flying in (10,000 stars, 4 time units).
$slod compare galaxy --scale paper --seconds 4 --camera fly-in --out "$o/galaxy-view" | tee "$o/galaxy-view.txt"

# Colliders (§5.1, Fig. 7): the cones scene side by side, and 20 s at every k under both
# models with the most particles found inside a collider in any frame (must be 0).
$slod compare cones --seconds 20 --out "$o/cones" | tee "$o/cones.txt"
mkdir -p docs/cones
cp "$o/cones/snapshots.png" docs/cones/snapshots.png
for model in rigid linear; do
    for k in 8 16 32 64; do
        $slod run cones --seconds 20 --model $model --max-cluster $k --json "$o/cones-run.json" > /dev/null
        python3 -c "import json; f = json.load(open('$o/cones-run.json')); print('$model k=$k: max penetrations', max(x['penetrations'] for x in f), 'over', len(f), 'frames')"
    done
done | tee "$o/cones-penetrations.txt"

# The linear model's split rules (paper scale).
$slod compare fountain --split-rule extent --out "$o/fountain-extent" | tee "$o/fountain-extent.txt"

# Where the SLOD galaxy's error comes from (one run each).
for args in "--no-slod" "--max-cluster 1" "--max-cluster 1 --bypass" "--max-cluster 16" \
    "--max-cluster 16 --bypass" "--max-cluster 16 --breadth 0.4" "--max-cluster 16 --heavy-max-cluster 2" \
    "--max-cluster 16 --galaxy-cell-breadths 8"; do
    echo "== slod run galaxy --stars 10000 --seconds 2 --energy-every 2 $args"
    # shellcheck disable=SC2086
    $slod run galaxy --stars 10000 --seconds 2 --energy-every 2 $args | grep -E "^t=  2.00|^median"
done | tee "$o/galaxy-ablation.txt"

# Issue 9's galaxy: both motion models side by side (10,000 stars, 4 time units), energy and
# Lagrangian radii once a time unit; then the heavy band's cluster size, both models, k = 32.
$slod compare galaxy --stars 10000 --seconds 4 --out "$o/galaxy-models" | tee "$o/galaxy-models.txt"
for h in 1 2 4 8; do
    echo "== slod compare galaxy --stars 10000 --seconds 4 --sizes 32 --heavy-max-cluster $h"
    $slod compare galaxy --stars 10000 --seconds 4 --sizes 32 --heavy-max-cluster "$h" \
        --out "$o/galaxy-heavy-$h" | grep -E "^\| slod|^\| subsample|θ=1 "
done | tee "$o/galaxy-heavy.txt"
# What tidal tensors cost a Barnes-Hut interaction.
cargo run --release --example tidal_cost | tee "$o/tidal-cost.txt"

# The 1,000,000-star galaxy.
for args in "--max-cluster 64" "--max-cluster 256 --heavy-max-cluster 64 --breadth 0.25"; do
    echo "== slod run galaxy --scale large --seconds 0.3 --energy-every 0 $args"
    # shellcheck disable=SC2086
    $slod run galaxy --scale large --seconds 0.3 --energy-every 0 $args | tail -2
done | tee "$o/galaxy-1m.txt"

# Barnes-Hut: opening angle and quadrupoles; the crates.io peers; 1 against 2 threads.
cargo run --release --example opening_angle | tee "$o/opening-angle.txt"
cargo bench --bench gravity 2>&1 | tee "$o/bench-gravity.txt" | grep -E "^N =|^  |time:|^gravity"
