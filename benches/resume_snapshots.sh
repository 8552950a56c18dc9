#!/usr/bin/env bash
# Usage: benches/resume_snapshots.sh SEED CORE MINUTES
# Resumes the bare recipe among the risers (fixed-h128-both, runs/h128_guard) of seed SEED from its
# 20-minute checkpoint, in a copy (runs/h128_bare45), on core CORE for MINUTES, and exports a
# snapshot every 150 s. Needs the release binary at $EXE (default /tmp/frozen/target/release/huauv).
set -u
REPO=$(cd "$(dirname "$0")/.." && pwd)
seed=$1; core=$2; minutes=$3
EXE=${EXE:-/tmp/frozen/target/release/huauv}
dir=$REPO/runs/h128_bare45/seed_$seed
rm -rf "$dir"; mkdir -p "$dir"
cp -r $REPO/runs/h128_guard/seed_$seed/fixed-h128-both/run "$dir/run"
taskset -c "$core" "$EXE" train --resume "$dir/run" --episodes 1000000 > "$dir/train.log" 2>&1 &
pid=$!
start=$(date +%s); k=0
while [ $(( $(date +%s) - start )) -lt $(( minutes * 60 )) ]; do
  sleep 150
  k=$((k+1))
  "$EXE" export-policy "$dir/run" "$dir/snap_$(printf %03d $k)" > /dev/null 2>&1
  echo "seed $seed snapshot $k at $(( ($(date +%s) - start) / 60 )) min: $(python3 -c "import json;print(json.load(open('$dir/run/checkpoint/state.json'))['progress']['updates'])")"
done
kill $pid; wait $pid 2>/dev/null
echo "seed $seed done"
