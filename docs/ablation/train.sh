#!/usr/bin/env bash
# The ablation of the CAADRL paper on pdp20-cluster: the full model and the
# three variants without its parts, trained with the same budget, seed, data
# stream and hyper-parameters (checkpoints/pdp20-cluster/train.toml), all
# synchronous (--max-staleness 0: exactly on-policy POMO, so staleness cannot
# favour one variant; two workers sample each batch), then evaluated alike (docs/ablation/report.toml) and
# their curves drawn in one figure.
#
#   docs/ablation/train.sh            # 500 steps of 64 instances each (32 000 instances)
#   docs/ablation/train.sh 2000       # a larger budget: resumes every variant and goes on
#
# Runs live in runs/ablation/VARIANT (checkpoint, metrics, MCAP logs; not
# shipped). Then docs/ablation/results.md (`learner report`), curves.md and
# plots/ (`learner compare`) are rewritten from them.
# LEARNER=PATH uses a built learner (with `actor` beside it) instead of building.
set -euo pipefail
cd "$(dirname "$0")/../.."
steps=${1:-500}
if [ -z "${LEARNER:-}" ]; then
  cargo build --release -q -p learner -p actor
fi
bin=${LEARNER:-${CARGO_TARGET_DIR:-target}/release/learner}
for variant in caadrl no_encoder no_decoder pomo; do
  log=runs/ablation/$variant
  args=(--config checkpoints/pdp20-cluster/train.toml --run "ablation-$variant" --log-dir "$log"
        --max-steps "$steps" --max-staleness 0 --workers-per-actor 2 --eval-every 100 --model "{\"variant\": \"$variant\"}")
  [ -f "$log/checkpoint/state.json" ] && args+=(--resume)
  "$bin" "${args[@]}"
done
"$bin" report docs/ablation/report.toml --out docs/ablation
runs=()
for variant in caadrl no_encoder no_decoder pomo; do
  mapfile -t logs < <(ls runs/ablation/$variant/run.mcap; ls -v runs/ablation/$variant/run-from-step-*.mcap 2>/dev/null || true)
  runs+=("$variant=$(IFS=,; echo "${logs[*]}")")
done
"$bin" compare "${runs[@]}" --plot docs/ablation/plots > docs/ablation/curves.md
