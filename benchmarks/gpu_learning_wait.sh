#!/usr/bin/env bash
# Wait (at most WAIT seconds) for the runs started by gpu_learning_start.sh to finish, then copy
# each run's metrics, summary, config and log tail under $OUT (whatever state it is in).
set -uo pipefail
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT"
end=$(( $(date +%s) + ${WAIT:-540} ))
while [ "$(date +%s)" -lt "$end" ] && pgrep -f "gem_mjx.cli train" > /dev/null; do sleep 5; done
nvidia-smi --query-gpu=name --format=csv,noheader
for log in /tmp/gem_runs/*.log; do
  name=$(basename "$log" .log); dir=/tmp/gem_runs/$name
  echo "=== $name"; grep -v "^\s*$" "$log" | tail -6
  tail -c 4000000 "$log" > "$OUT/${name}_train.log"
  for f in metrics.jsonl summary.json config.yaml; do [ -f "$dir/$f" ] && cp "$dir/$f" "$OUT/${name}_$f"; done
done
pgrep -fa "gem_mjx.cli train" | cut -c1-120 || echo "no run in progress"
