#!/usr/bin/env bash
# One full DSAC update, burn (huauv) against PyTorch, on this machine, in one run: the two
# implementations take turns, three rounds, so that a change in the machine's speed shows up in
# both. Run by hand (not part of the tests):
#
#     python3 -m venv /tmp/torch && /tmp/torch/bin/pip install torch numpy
#     PYTHON=/tmp/torch/bin/python bash benches/dsac_update_compare.sh
#
# Needs a release build (cargo build --release) and PyTorch in $PYTHON (default python3).
set -euo pipefail
cd "$(dirname "$0")/.."
python="${PYTHON:-python3}"
huauv="${HUAUV:-${CARGO_TARGET_DIR:-target}/release/huauv}"
threads="${THREADS:-2}"
for round in 1 2 3; do
    echo "== round $round"
    "$huauv" bench dsac --updates 100 | sed -n '1,2p'
    "$python" benches/dsac_update_torch.py --threads "$threads" --updates 50
    "$python" benches/dsac_update_torch.py --threads "$threads" --updates 50 --hand-gradient
done
