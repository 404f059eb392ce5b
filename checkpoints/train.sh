#!/usr/bin/env bash
# Trains, or continues, one shipped policy with the training server as its
# train.toml sets it up (local actors over iceoryx2, or `inline = true`: the
# learner samples its own rollouts), then refreshes its directory here: the f16
# weights and state.json (`learner export`), summary.md (`learner replay
# --summary`) and plots/ (`learner replay --plot`).
#
#   checkpoints/train.sh pdp20-cluster          # to max_steps of checkpoints/pdp20-cluster/train.toml
#   checkpoints/train.sh pdp20-cluster 6000     # a larger budget: resumes and goes on to step 6000
#   MAX_TIME=3600 checkpoints/train.sh pdp80-uniform 100000   # ... or stops after an hour of training
#
# The run itself lives in runs/ship/CLASS (the full checkpoint with the
# optimiser, metrics.jsonl and the MCAP logs, one per invocation); it is not
# shipped, so keep it to continue training later; without it (a new machine)
# the run starts from the shipped policy here with a fresh optimiser
# (`learner --init-from`); FROM_SCRATCH=1 trains anew from step 0 instead
# (to reproduce a policy). Run from any directory.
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
if [ -f "$log/checkpoint/state.json" ]; then
  args+=(--resume)
elif [ -z "${FROM_SCRATCH:-}" ] && [ -f "$dir/state.json" ]; then
  # No run here (a new machine: runs/ is not shipped), but a shipped policy:
  # start from it with a fresh optimiser. Its summary and plots so far move to
  # history/, since this run's logs begin at its step.
  step=$(sed -n 's/^ *"step": *\([0-9]*\).*/\1/p' "$dir/state.json")
  mkdir -p "$dir/history"
  [ -f "$dir/summary.md" ] && mv "$dir/summary.md" "$dir/history/summary-to-step-$step.md"
  [ -d "$dir/plots" ] && mv "$dir/plots" "$dir/history/plots-to-step-$step"
  mkdir -p "$log/initial-policy"
  cp "$dir/model.bpk" "$dir/state.json" "$log/initial-policy/"
  args+=(--init-from "$log/initial-policy")
fi
[ -n "${2:-}" ] && args+=(--max-steps "$2")
[ -n "${MAX_TIME:-}" ] && args+=(--max-time "$MAX_TIME")
"$bin" "${args[@]}"
"$bin" export --checkpoint "$log/checkpoint" --out "$dir"
logs=()
[ -f "$log/run.mcap" ] && logs+=("$log/run.mcap")
mapfile -t -O "${#logs[@]}" logs < <(ls -v "$log"/run-from-step-*.mcap 2>/dev/null || true)
"$bin" replay "${logs[@]}" --summary > "$dir/summary.md"
"$bin" replay "${logs[@]}" --plot "$dir/plots"
