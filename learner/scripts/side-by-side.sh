#!/usr/bin/env bash
# The README's side-by-side speed table: `learner bench` (CAADRL and the plain
# POMO network) against ../shared/reference/pomo_reference.py, on this machine.
#
#   learner/scripts/side-by-side.sh > speed.md        # all rows, 3 rounds of 4 s each
#   ROUNDS=5 SECONDS_EACH=8 learner/scripts/side-by-side.sh "train 64 pdp20" "greedy 100 pdp80"
#
# Why rounds: the machine this project is measured on changes speed by up to
# 2x within minutes (other tenants), so one long run of each program can land
# in different phases. Each round runs the three programs back to back; the
# ratios are taken within a round and the table shows their median (and the
# median instances/s of each program).
#
# Environment: LEARNER (a built learner binary; default the release build
# under CARGO_TARGET_DIR or target/), PY (a Python with torch; default what
# ../shared/reference/setup.sh prints), ROUNDS (3), SECONDS_EACH (4).
# Stop other work on the machine first: this measures whatever shares it.
set -euo pipefail
cd "$(dirname "$0")/../.."
learner=${LEARNER:-${CARGO_TARGET_DIR:-target}/release/learner}
[ -x "$learner" ] || { echo "side-by-side.sh: no learner at $learner: run cargo build --release -p learner, or set LEARNER" >&2; exit 2; }
reference=../shared/reference/pomo_reference.py
[ -f "$reference" ] || { echo "side-by-side.sh: no $reference" >&2; exit 2; }
py=${PY:-$(bash ../shared/reference/setup.sh)}
rounds=${ROUNDS:-3}
secs=${SECONDS_EACH:-4}
rows=("$@")
if [ ${#rows[@]} -eq 0 ]; then
  rows=("train 64 pdp10" "train 64 pdp20" "train 64 pdp40" "train 64 pdp80"
        "rollout 64 pdp20" "rollout 64 pdp80"
        "greedy 100 pdp10" "greedy 100 pdp20" "greedy 100 pdp40" "greedy 100 pdp80")
fi
lines=$(mktemp)
trap 'rm -f "$lines"' EXIT
echo "side-by-side.sh: $(date -u +%FT%TZ), $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), $rounds rounds of ${secs} s" >&2
for row in "${rows[@]}"; do
  read -r what batch problem <<< "$row"
  for r in $(seq "$rounds"); do
    args=(--problem "$problem" --what "$what" --batch "$batch" --seconds "$secs")
    for prog in caadrl pomo torch; do
      case $prog in
        caadrl) out=$("$learner" bench "${args[@]}" 2>/dev/null | tail -1) ;;
        pomo) out=$("$learner" bench "${args[@]}" --model '{"variant": "pomo"}' 2>/dev/null | tail -1) ;;
        torch) out=$(OMP_WAIT_POLICY=PASSIVE "$py" "$reference" "${args[@]}" 2>/dev/null | tail -1) ;;
      esac
      echo "$what $batch $problem $r $prog $out" >> "$lines"
      echo "  $what $problem round $r $prog done" >&2
    done
  done
done
python3 - "$lines" <<'EOF'
import json, statistics, sys
rows, order = {}, []
for line in open(sys.argv[1]):
    what, batch, problem, rnd, prog, out = line.split(" ", 5)
    key = (what, int(batch), problem)
    if key not in rows:
        rows[key] = {}
        order.append(key)
    rows[key].setdefault(int(rnd), {})[prog] = json.loads(out)
print("| problem | what | batch | CAADRL | plain POMO (ours) | PyTorch reference | CAADRL / PyTorch | POMO / PyTorch | ratio range (CAADRL / PyTorch) | RSS MiB (CAADRL / PyTorch) |")
print("|---|---|---|---|---|---|---|---|---|---|")
for key in order:
    rounds = [r for r in rows[key].values() if len(r) == 3]
    ips = {p: [r[p]["instances_per_s"] for r in rounds] for p in ("caadrl", "pomo", "torch")}
    ours = [r["caadrl"]["instances_per_s"] / r["torch"]["instances_per_s"] for r in rounds]
    pomo = [r["pomo"]["instances_per_s"] / r["torch"]["instances_per_s"] for r in rounds]
    rss = (max(r["caadrl"]["peak_rss_mb"] for r in rounds), max(r["torch"]["peak_rss_mb"] for r in rounds))
    med = statistics.median
    what, batch, problem = key
    print(f"| {problem} | {what} | {batch} | {med(ips['caadrl']):.2f} | {med(ips['pomo']):.2f} | {med(ips['torch']):.2f} "
          f"| {med(ours):.2f} | {med(pomo):.2f} | {min(ours):.2f}-{max(ours):.2f} | {rss[0]:.0f} / {rss[1]:.0f} |")
EOF
