#!/usr/bin/env bash
# Scaling across hosts, measured on one machine: the learner in one network
# namespace pinned to one core, one gRPC actor in another namespace pinned to
# another core (a veth pair between them, as learner/tests/netns.rs does), plus
# the per-core rates of `learner bench`. Prints a Markdown table per problem.
#
#   sudo learner/scripts/scaling.sh                   # pdp20 and pdp80, 60 s runs
#   SECONDS_EACH=30 sudo learner/scripts/scaling.sh pdp20
#
# Needs root and `ip` (network namespaces) and `taskset`, and at least 2 cores.
# Environment: LEARNER (default the release build under CARGO_TARGET_DIR or
# target/, with `actor` beside it), SECONDS_EACH (60), BATCH (64), STALENESS
# (--max-staleness, 2).
# Stop other work on the machine first.
set -euo pipefail
cd "$(dirname "$0")/../.."
learner=${LEARNER:-${CARGO_TARGET_DIR:-target}/release/learner}
actor=$(dirname "$learner")/actor
[ -x "$learner" ] && [ -x "$actor" ] || { echo "scaling.sh: no learner and actor at $learner: cargo build --release" >&2; exit 2; }
[ "$(nproc)" -ge 2 ] || { echo "scaling.sh: needs 2 cores, one per host" >&2; exit 2; }
secs=${SECONDS_EACH:-60}
batch=${BATCH:-64}
# As deploy/run.toml: across hosts the actors roll out while the learner trains.
staleness=${STALENESS:-2}
problems=("$@")
[ ${#problems[@]} -gt 0 ] || problems=(pdp20 pdp80)
tag=$$
work=$(mktemp -d)
cleanup() {
  pkill -f "run scale-$tag" 2>/dev/null || true
  ip netns del "sl-$tag" 2>/dev/null || true
  ip netns del "sa-$tag" 2>/dev/null || true
  rm -rf "$work"
}
trap cleanup EXIT
ip netns add "sl-$tag"
ip netns add "sa-$tag"
ip -n "sl-$tag" link add vl type veth peer name va netns "sa-$tag"
ip -n "sl-$tag" addr add 10.78.1.1/24 dev vl
ip -n "sa-$tag" addr add 10.78.1.2/24 dev va
for ns in "sl-$tag" "sa-$tag"; do ip -n "$ns" link set lo up; done
ip -n "sl-$tag" link set vl up
ip -n "sa-$tag" link set va up

rate() { # what problem threads -> instances/s of `learner bench`
  RAYON_NUM_THREADS=$3 taskset -c 0-$(($3 - 1)) "$learner" bench --what "$1" --problem "$2" --batch "$batch" --seconds 10 |
    python3 -c 'import json,sys; print(round(json.loads(sys.stdin.read())["instances_per_s"], 1))'
}

echo "scaling.sh: $(date -u +%FT%TZ), $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), batch $batch, $secs s runs" >&2
for p in "${problems[@]}"; do
  learn1=$(rate learn "$p" 1)
  roll1=$(rate rollout "$p" 1)
  run="scale-$tag-$p"
  RAYON_NUM_THREADS=1 ip netns exec "sl-$tag" taskset -c 0 "$learner" --problem "$p-uniform" --batch-size "$batch" \
    --max-time "$secs" --max-staleness "$staleness" --port 50151 --bind 10.78.1.1 --run "$run" --log-dir "$work/$p" > "$work/$p.log" 2>&1 &
  lp=$!
  RAYON_NUM_THREADS=1 ip netns exec "sa-$tag" taskset -c 1 "$actor" --learner http://10.78.1.1:50151 --run "$run" \
    --workers 1 > "$work/$p-actor.log" 2>&1 &
  wait $lp || { tail -20 "$work/$p.log" >&2; exit 1; }
  python3 - "$work/$p/summary.json" "$p" "$learn1" "$roll1" "$batch" "$work/$p/checkpoint/model.bpk" "$staleness" <<'EOF'
import json, os, sys
s = json.load(open(sys.argv[1]))
staleness = sys.argv[7]
mb = os.path.getsize(sys.argv[6]) / 1e6
p, learn1, roll1, batch = sys.argv[2], float(sys.argv[3]), float(sys.argv[4]), int(sys.argv[5])
inst = s["instances_per_s"]
print(f"\n{p}, batch {batch}, --max-staleness {staleness}:\n")
print("| measure | value |\n|---|---|")
print(f"| `learner bench --what learn`, 1 core | {learn1} instances/s |")
print(f"| `learner bench --what rollout`, 1 core | {roll1} instances/s |")
print(f"| learner (1 core) fed by one gRPC actor (1 core) in another namespace | {inst:.1f} instances/s, "
      f"{s['steps_per_s']:.2f} steps/s, idle {100 * s['idle_fraction']:.1f} %, "
      f"stale {100 * s['dropped_stale'] / max(1, s['received']):.1f} % |")
print(f"| its share of the 1-core bench | {100 * inst / learn1:.0f} % |")
print(f"| actor cores that keep one learner core busy (bench learn / rollout) | {learn1 / roll1:.2f} |")
print(f"| weights sent to each actor per step | {mb:.1f} MB, {mb * s['steps_per_s']:.1f} MB/s at this step rate |")
EOF
  sleep 1
done
