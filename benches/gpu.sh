#!/usr/bin/env bash
# The prepared GPU check (issue 35): builds huauv with the `gpu` feature and measures every GPU
# path against the CPU on this machine, with `huauv bench gpu`: the bulk LiDAR and sonar at
# 1,024 to 65,536 poses (rays/s), the off-screen renderer at 640 x 480 (frames/s; it has no CPU
# counterpart) and DSAC's learner on burn's wgpu backend (ms per update, fixed and IQN
# fractions). It prints one table, naming the adapter of every GPU row and marking software
# ones (lavapipe, llvmpipe) as such, and writes it to OUT/gpu_bench.csv (atomically).
#
#   bash benches/gpu.sh [--smoke] [--out DIR] [--bin PATH]
#
# --smoke  small sizes (64 and 1,024 poses, 5 frames, one small update): seconds on lavapipe,
#          a check that every path runs, for CI (tests/all.sh). Not a measurement.
# --out    folder of gpu_bench.csv (default results/gpu_bench; created if missing).
# --bin    an already built `huauv` (built with --features gpu): skips the build, for a
#          machine that cannot build (no registry).
#
# Exits non-zero when the build fails or any measurement fails or gives no figure. The
# measurements take about a minute on 16 cores with a GPU (fixed minimum time per cell, fixed
# update counts); the build is the rest: it honours CARGO_TARGET_DIR, and with a warm folder
# only the crates whose features the `gpu` feature changes are rebuilt (burn's wgpu backend and
# what shares dependencies with it).
set -euo pipefail
cd "$(dirname "$0")/.."

smoke=()
out=results/gpu_bench
bin=""
while [ $# -gt 0 ]; do
    case "$1" in
        --smoke) smoke=(--smoke); shift ;;
        --out) out="${2:?--out needs a folder}"; shift 2 ;;
        --bin) bin="${2:?--bin needs the path of a huauv binary}"; shift 2 ;;
        -h|--help) sed -n '2,22p' "$0"; exit 0 ;;
        *) echo "benches/gpu.sh: unknown argument \`$1\` (expected --smoke, --out DIR, --bin PATH)" >&2; exit 2 ;;
    esac
done

# The Vulkan loader wants a runtime dir; a headless shell may have none.
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-$(mktemp -d)}"

start=$(date +%s)
if [ -z "$bin" ]; then
    echo "== build: cargo build --release --features gpu --bin huauv"
    cargo build --release --features gpu --bin huauv
    # The project sets no target folder in a cargo config: CARGO_TARGET_DIR or ./target.
    bin="${CARGO_TARGET_DIR:-target}/release/huauv"
fi
built=$(date +%s)
[ -x "$bin" ] || { echo "benches/gpu.sh: $bin is not an executable huauv" >&2; exit 1; }
echo "== build: $((built - start)) s"

echo "== $bin bench gpu ${smoke[*]} --out $out"
"$bin" bench gpu "${smoke[@]}" --out "$out"
[ -s "$out/gpu_bench.csv" ] || { echo "benches/gpu.sh: no $out/gpu_bench.csv" >&2; exit 1; }
done_s=$(date +%s)
echo "== gpu.sh: build $((built - start)) s, measurements $((done_s - built)) s, total $((done_s - start)) s"
