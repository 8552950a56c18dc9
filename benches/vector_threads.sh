#!/bin/bash
# Two threads in one vector env against two pinned one-thread processes, for two builds of
# huauv (say, before and after a change), in interleaved rounds (the VM's speed drifts within a
# minute, so each comparison is taken within its round); 64 and 256 envs, Env 2 air. Prints CSV
# of env steps/s. Needs 2 cores.
#   bash benches/vector_threads.sh OLD/huauv target/release/huauv > docs/data/bench/vector/vector_threads.csv
OLD=${1:?usage: benches/vector_threads.sh OLD_HUAUV NEW_HUAUV}
NEW=${2:?usage: benches/vector_threads.sh OLD_HUAUV NEW_HUAUV}
S=${SECS:-2}
TMP=$(mktemp -d)
rate() { "$@" | tail -1 | awk '{print $3}'; }
echo "round,envs,old_2_threads,new_2_threads,two_processes"
for r in $(seq 1 ${ROUNDS:-5}); do
  for n in 64 256; do
    a=$(rate "$OLD" bench vector --envs $n --threads 2 --seconds $S)
    b=$(rate "$NEW" bench vector --envs $n --threads 2 --seconds $S)
    rate taskset -c 0 "$NEW" bench vector --envs $n --threads 1 --seconds $S > $TMP/p0 &
    rate taskset -c 1 "$NEW" bench vector --envs $n --threads 1 --seconds $S > $TMP/p1
    wait
    echo "$r,$n,$a,$b,$(( $(cat $TMP/p0) + $(cat $TMP/p1) ))"
  done
done
