#!/usr/bin/env bash
# Time to quality: the README's default training for a wall-time budget, once
# with the learner sampling its own rollouts (`learner --inline`, the main job)
# and once with two local actors (`learner --actors 2`), then the PyTorch POMO
# reference (../shared/reference/pomo_ttq.py) for the same budget, one after
# the other on this machine; each followed by multi-start greedy (plain and
# x8) on a shared set. Prints a Markdown table.
#
#   learner/scripts/time-to-quality.sh                      # pdp20-uniform, 600 s each
#   SECONDS_EACH=120 learner/scripts/time-to-quality.sh pdp10
#   SKIP_REFERENCE=1 learner/scripts/time-to-quality.sh     # this project's runs only
#   RUNS=inline SKIP_REFERENCE=1 learner/scripts/time-to-quality.sh   # one of them only
#   GENERATOR=cluster SKIP_REFERENCE=1 learner/scripts/time-to-quality.sh   # pdp20-cluster
#   LEARNER_ARGS="--self-imitation 0" SKIP_REFERENCE=1 learner/scripts/time-to-quality.sh   # plain POMO, no imitation
#
# Environment: LEARNER (a built learner; default the release build under
# CARGO_TARGET_DIR or target/, with `actor` beside it), PY (a Python with torch;
# default what ../shared/reference/setup.sh prints), SECONDS_EACH (600),
# BATCH (64), RUNS (which of this project's runs, in order: "inline actors"),
# LEARNER_ARGS (more flags for the learner, e.g. "--max-staleness 1"),
# GENERATOR (uniform, or cluster: the reference draws uniform instances only, so
# it needs SKIP_REFERENCE=1), KEEP_RUN (a directory to keep the runs' logs in,
# one subdirectory per run; default a temporary one, removed).
# Stop other work on the machine first: every program takes all its cores.
set -euo pipefail
cd "$(dirname "$0")/../.."
problem=${1:-pdp20}
secs=${SECONDS_EACH:-600}
batch=${BATCH:-64}
learner=${LEARNER:-${CARGO_TARGET_DIR:-target}/release/learner}
[ -x "$learner" ] || { echo "time-to-quality.sh: no learner at $learner: run cargo build --release, or set LEARNER" >&2; exit 2; }
generator=${GENERATOR:-uniform}
case "$generator" in
  uniform) ;;
  cluster) [ -n "${SKIP_REFERENCE:-}" ] || { echo "time-to-quality.sh: GENERATOR=cluster needs SKIP_REFERENCE=1 (pomo_ttq.py draws uniform instances only)" >&2; exit 2; } ;;
  *) echo "time-to-quality.sh: GENERATOR must be uniform or cluster, not $generator" >&2; exit 2 ;;
esac
data=../shared/data/$problem-$generator-v.jsonl
[ -f "$data" ] || { echo "time-to-quality.sh: no shared set $data (problem pdp10, pdp20, pdp40 or pdp80)" >&2; exit 2; }
if [ -n "${KEEP_RUN:-}" ]; then
  # The run's logs (metrics.jsonl, the validations in run.mcap) kept for a curve.
  work=$KEEP_RUN
  mkdir -p "$work"
else
  work=$(mktemp -d)
  trap 'rm -rf "$work"' EXIT
fi

gap() { # the mean gap line of `learner eval`
  "$learner" eval --data "$data" --solver model --checkpoint "$1" --augment "$2" 2>&1 |
    awk '/^mean gap/ {print $3}'
}

echo "time-to-quality.sh: $(date -u +%FT%TZ), $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), $problem-$generator, batch $batch, $secs s each" >&2
echo "| program | steps | instances trained | received | stale | learner idle | greedy gap % | greedy x8 gap % |"
echo "|---|---|---|---|---|---|---|---|"

for mode in ${RUNS:-inline actors}; do
  case "$mode" in
    inline) flags=(--inline) ;;
    actors) flags=(--actors 2) ;;
    *) echo "time-to-quality.sh: RUNS holds inline and/or actors, not $mode" >&2; exit 2 ;;
  esac
  run=$work/$mode
  # shellcheck disable=SC2086 # LEARNER_ARGS is a list of flags
  "$learner" "${flags[@]}" --problem "$problem-$generator" --batch-size "$batch" --max-time "$secs" \
    --port 0 --bind 127.0.0.1 --run "ttq-$$-$mode" --log-dir "$run" ${LEARNER_ARGS:-} \
    > "$work/$mode.log" 2>&1 || { tail -20 "$work/$mode.log" >&2; exit 1; }
  g1=$(gap "$run/checkpoint" 1)
  g8=$(gap "$run/checkpoint" 8)
  python3 - "$run/summary.json" "$g1" "$g8" "$batch" "${flags[*]}${LEARNER_ARGS:+ $LEARNER_ARGS}" <<'EOF'
import json, sys
s = json.load(open(sys.argv[1]))
g1, g8, batch, flags = sys.argv[2], sys.argv[3], int(sys.argv[4]), sys.argv[5]
stale = 100 * s["dropped_stale"] / max(1, s["received"])
print(f"| `learner {flags}` | {s['steps_this_run']} | {s['steps_this_run'] * batch} | {s['received']} "
      f"| {stale:.1f} % | {100 * s['idle_fraction']:.1f} % | {g1} | {g8} |")
EOF
done

if [ -z "${SKIP_REFERENCE:-}" ]; then
  py=${PY:-$(bash ../shared/reference/setup.sh)}
  OMP_WAIT_POLICY=PASSIVE "$py" ../shared/reference/pomo_ttq.py --problem "$problem" --seconds "$secs" \
    --batch "$batch" --data "$data" > "$work/ttq.json"
  python3 - "$work/ttq.json" <<'EOF'
import json, sys
r = json.loads(open(sys.argv[1]).read().strip().splitlines()[-1])
print(f"| PyTorch `pomo_ttq.py` | {r['steps']} | {r['instances']} | – | – | – | {r['greedy_x1_gap']} | {r['greedy_x8_gap']} |")
EOF
fi
