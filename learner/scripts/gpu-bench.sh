#!/usr/bin/env bash
# On a machine with a GPU: `learner bench --backend wgpu` against
# ../shared/reference/pomo_reference.py --device cuda, the same rows on the
# same GPU in one run, as a markdown table (stdout) with the ratio per row.
#
#   cargo build --release -p learner --features wgpu     # beforehand, where cargo is
#   LEARNER=target/release/learner learner/scripts/gpu-bench.sh > gpu.md
#   learner/scripts/gpu-bench.sh "train 512 pdp20"       # some rows only
#
# Rows default to training (sampling and the learner step, as the PyTorch
# script's train) at pdp20 and pdp80 with batches of 64 and 512. Each row runs
# ROUNDS rounds (default 2) of SECONDS_EACH seconds (default 10) per program,
# the two programs back to back within a round; the table shows medians. With
# the defaults it finishes in about 6 minutes after the first wgpu shader
# compilation. burn's CUDA backend is not in the comparison: its build script
# downloads LLVM, which the project's build machine cannot (docs/gpu.md).
#
# Environment: LEARNER (a learner built with --features wgpu; default the
# release build under CARGO_TARGET_DIR or target/), PY (a Python with torch;
# default python3), ROUNDS, SECONDS_EACH. Vulkan needs the loader
# (libvulkan.so.1) and the GPU's driver; the script says when it finds none.
set -euo pipefail
cd "$(dirname "$0")/../.."
learner=${LEARNER:-${CARGO_TARGET_DIR:-target}/release/learner}
[ -x "$learner" ] || { echo "gpu-bench.sh: no learner at $learner: build it with --features wgpu, or set LEARNER" >&2; exit 2; }
reference=../shared/reference/pomo_reference.py
[ -f "$reference" ] || { echo "gpu-bench.sh: no $reference" >&2; exit 2; }
py=${PY:-python3}
"$py" -c 'import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)' ||
  { echo "gpu-bench.sh: $py has no torch with CUDA (set PY)" >&2; exit 2; }
ldconfig -p | grep -q 'libvulkan.so.1' ||
  { echo "gpu-bench.sh: no Vulkan loader (libvulkan.so.1): install libvulkan1 or carry it" >&2; exit 2; }
rounds=${ROUNDS:-2}
secs=${SECONDS_EACH:-10}
rows=("$@")
[ ${#rows[@]} -gt 0 ] || rows=("train 64 pdp20" "train 512 pdp20" "train 64 pdp80" "train 512 pdp80")
gpu=$("$py" -c 'import torch; print(torch.cuda.get_device_name(0))')
lines=$(mktemp)
trap 'rm -f "$lines"' EXIT
echo "gpu-bench.sh: $(date -u +%FT%TZ), $gpu, $rounds rounds of ${secs} s" >&2
# One untimed call first: wgpu compiles its shaders on first use and caches them for the process only.
"$learner" bench --backend wgpu --what train --problem pdp20 --batch 8 --seconds 0 --min-runs 1 > /dev/null
for row in "${rows[@]}"; do
  read -r what batch problem <<< "$row"
  args=(--problem "$problem" --what "$what" --batch "$batch" --seconds "$secs")
  for r in $(seq "$rounds"); do
    out=$("$learner" bench --backend wgpu "${args[@]}" | tail -1)
    echo "$what $batch $problem $r caadrl $out" >> "$lines"
    out=$("$py" "$reference" "${args[@]}" --device cuda | tail -1)
    echo "$what $batch $problem $r torch $out" >> "$lines"
    echo "  $row round $r done" >&2
  done
done
python3 - "$lines" "$gpu" <<'EOF'
import json, statistics, sys
rows, order = {}, []
for line in open(sys.argv[1]):
    what, batch, problem, rnd, prog, out = line.split(" ", 5)
    key = (what, int(batch), problem)
    if key not in rows:
        rows[key] = {}
        order.append(key)
    rows[key].setdefault(int(rnd), {})[prog] = json.loads(out)["instances_per_s"]
print(f"GPU: {sys.argv[2]}\n")
print("| problem | what | batch | CAADRL wgpu inst/s | PyTorch cuda inst/s | ratio | ratio per round |")
print("|---|---|---|---|---|---|---|")
for key in order:
    rounds = rows[key].values()
    ours = [r["caadrl"] for r in rounds]
    theirs = [r["torch"] for r in rounds]
    ratios = [r["caadrl"] / r["torch"] for r in rounds]
    what, batch, problem = key
    print(f"| {problem} | {what} | {batch} | {statistics.median(ours):.1f} | {statistics.median(theirs):.1f} "
          f"| {statistics.median(ratios):.2f} | {', '.join(f'{x:.2f}' for x in ratios)} |")
EOF
