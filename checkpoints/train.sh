#!/usr/bin/env bash
# Trains, or continues, one shipped policy with the actor-learner system (one
# local actor over iceoryx2), then refreshes its directory here: the f16
# weights and state.json (`learner export`), summary.md (`learner replay
# --summary`) and plots/ (`learner replay --plot`).
#
#   checkpoints/train.sh pdp20-cluster          # to max_steps of checkpoints/pdp20-cluster/train.toml
#   checkpoints/train.sh pdp20-cluster 6000     # a larger budget: resumes and goes on to step 6000
#
# The run itself lives in runs/ship/CLASS (the full checkpoint with the
# optimiser, metrics.jsonl and the MCAP logs, one per invocation); it is not
# shipped, so keep it to continue training later. Run from any directory.
set -euo pipefail
cd "$(dirname "$0")/.."
class=${1:?usage: checkpoints/train.sh CLASS [MAX_STEPS]}
dir=checkpoints/$class
log=runs/ship/$class
[ -f "$dir/train.toml" ] || { echo "train.sh: no $dir/train.toml (classes: $(ls checkpoints | grep -v train.sh | tr '\n' ' '))" >&2; exit 2; }
# LEARNER=PATH uses a built learner (with `actor` beside it) instead of building.
if [ -z "${LEARNER:-}" ]; then
  cargo build --release -q -p learner -p actor
fi
bin=${LEARNER:-${CARGO_TARGET_DIR:-target}/release/learner}
args=(--config "$dir/train.toml" --log-dir "$log")
[ -f "$log/checkpoint/state.json" ] && args+=(--resume)
[ -n "${2:-}" ] && args+=(--max-steps "$2")
"$bin" "${args[@]}"
"$bin" export --checkpoint "$log/checkpoint" --out "$dir"
mapfile -t logs < <(ls "$log"/run.mcap; ls -v "$log"/run-from-step-*.mcap 2>/dev/null || true)
"$bin" replay "${logs[@]}" --summary > "$dir/summary.md"
"$bin" replay "${logs[@]}" --plot "$dir/plots"
