#!/usr/bin/env bash
# Flamegraph of one `slod` invocation, sampled in-process by pprof (250 Hz, all threads).
#
#   profiling/flamegraph.sh run fountain --scale large --seconds 5
#   OUT=profiling/out/baseline.svg profiling/flamegraph.sh run fountain --no-slod --seconds 5
#
# Arguments are passed to `target/release/slod` as they are; `--flamegraph FILE` is appended,
# so they must form a `slod run ...` command (only `run` takes `--flamegraph`).
# The output file is $OUT (default profiling/out/flamegraph.svg), relative to the crate root.
set -euo pipefail

cd "$(dirname "${BASH_SOURCE[0]}")/.."

if [[ $# -eq 0 || "$1" != "run" ]]; then
    echo "usage: OUT=FILE.svg $0 run SCENE [slod run options...]" >&2
    exit 2
fi

out="${OUT:-profiling/out/flamegraph.svg}"
mkdir -p "$(dirname "$out")"

cargo build --release --features profile
target/release/slod "$@" --flamegraph "$out"

if [[ ! -s "$out" ]]; then
    # pprof writes an empty file when it took no samples (4 ms apart): a paper-scale run is
    # only some milliseconds of CPU. Profile `--scale large`, or the benches (profiling/README.md).
    echo "flamegraph.sh: $out is missing or empty: no samples at 250 Hz; the run was too" \
        "short (try --scale large, or cargo bench --bench field_step -- --profile-time 5)" >&2
    exit 1
fi
echo "flamegraph: $out ($(wc -c <"$out") bytes)"
