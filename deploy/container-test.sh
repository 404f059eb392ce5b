#!/usr/bin/env bash
# The container test: the image built without a registry, and deploy/compose.yaml
# run for real on this machine (a learner and two actors over gRPC with the
# shared token, on a network this test creates and marks internal), then
# crashed and cut off on purpose. Every check reads the run's own files (the
# metrics and summary in the volume) or Docker's state, with deadlines, never
# fixed sleeps. It shows that:
#   1. actors join and the training advances;
#   2. an actor killed as a crash kills it (SIGKILL to its main process from
#      the host) comes back by its restart policy and rejoins, steps going on;
#   3. an actor cut off the network past the learner's timeout loses its
#      slot, and after `docker network connect` rejoins by itself;
#   4. the learner killed and started again resumes from its checkpoint
#      (--resume-if-present), the actors follow it, and stopped by SIGTERM it
#      writes its checkpoint and summary; those and the MCAP logs are in the
#      volume on the host;
#   5. the accounting identity holds in the final summary.
# It removes the containers, network, volume and images it made.
#
#   deploy/container-test.sh            # needs root; installs and starts dockerd when none answers
#
# BIN_DIR=DIR packs the binaries in DIR (default: target/release, built with
# cargo when missing; .ci/run packs its debug build). KEEP_BASE=1 keeps the
# debootstrapped base image for the next run. The base image takes about a
# minute to make, the rest about a minute and a half on a 2-core machine.
set -euo pipefail
cd "$(dirname "$0")/.."
say() { echo "container-test: $*"; }
fail() {
  echo "container-test: FAIL: $*" >&2
  exit 1
}

project=caadrl-ct-$$
image=caadrl:container-test
base=caadrl-base:bookworm
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT # replaced by the full cleanup once compose is known
made_base=0
compose=()

# Debian packages, with one `apt-get update` first (a fresh machine's lists may be stale).
updated=0
apt_install() {
  [ "$(id -u)" = 0 ] || fail "$* missing, and this is not root to install it"
  say "installing $* from Debian"
  if [ $updated = 0 ]; then
    apt-get update -q >"$work/apt.log" 2>&1 || { tail -20 "$work/apt.log" >&2; fail "apt-get update failed"; }
    updated=1
  fi
  DEBIAN_FRONTEND=noninteractive apt-get install -y -q "$@" >"$work/apt.log" 2>&1 ||
    { tail -20 "$work/apt.log" >&2; fail "apt-get install $* failed"; }
}

# --- a docker daemon ---------------------------------------------------------
if ! docker info >/dev/null 2>&1; then
  [ "$(id -u)" = 0 ] || fail "no docker daemon answers and this is not root: start dockerd, or run as root"
  command -v dockerd >/dev/null || apt_install docker.io
  say "starting dockerd"
  (dockerd >"$work/dockerd.log" 2>&1 &)
  for _ in $(seq 1 60); do docker info >/dev/null 2>&1 && break; sleep 1; done
  docker info >/dev/null 2>&1 || { tail -20 "$work/dockerd.log" >&2; fail "dockerd did not answer within 60 s"; }
fi
if docker compose version >/dev/null 2>&1; then
  compose=(docker compose)
elif command -v docker-compose >/dev/null; then
  compose=(docker-compose)
else
  apt_install docker-compose
  compose=(docker-compose)
fi

dc() { "${compose[@]}" -p "$project" -f deploy/compose.yaml -f "$work/override.yaml" "$@"; }

cleanup() {
  local rc=$?
  if [ $rc -ne 0 ] && [ -f "$work/override.yaml" ]; then
    echo "--- learner log (last 30 lines) ---" >&2
    dc logs --no-color --tail 30 learner >&2 2>/dev/null || true
    echo "--- actor logs (last 10 lines each) ---" >&2
    dc logs --no-color --tail 10 actor >&2 2>/dev/null || true
  fi
  [ -f "$work/override.yaml" ] && dc down -v --remove-orphans >/dev/null 2>&1 || true
  docker image rm -f "$image" >/dev/null 2>&1 || true
  if [ "$made_base" = 1 ] && [ -z "${KEEP_BASE:-}" ]; then docker image rm -f "$base" >/dev/null 2>&1 || true; fi
  rm -rf "$work"
  exit $rc
}
trap cleanup EXIT

# --- the image, without a registry -------------------------------------------
if ! docker image inspect "$base" >/dev/null 2>&1; then
  command -v debootstrap >/dev/null || apt_install debootstrap
  deploy/base-image.sh "$base" "$(. /etc/os-release && echo "$VERSION_CODENAME")"
  made_base=1
fi
bin=${BIN_DIR:-${CARGO_TARGET_DIR:-target}/release}
if [ ! -x "$bin/learner" ] || [ ! -x "$bin/actor" ]; then
  [ -z "${BIN_DIR:-}" ] || fail "BIN_DIR=$BIN_DIR holds no learner and actor"
  say "building the binaries (cargo build --release -p learner -p actor)"
  cargo build --release -q -p learner -p actor
fi
mkdir -p "$work/ctx"
for b in learner actor; do
  # Debug information is not needed in the image (debug builds carry hundreds of MB).
  strip -o "$work/ctx/$b" "$bin/$b" 2>/dev/null || cp "$bin/$b" "$work/ctx/$b"
done
DOCKER_BUILDKIT=0 docker build -q -f deploy/Dockerfile --target packed \
  --build-arg RUNTIME_IMAGE="$base" -t "$image" "$work/ctx" >"$work/build.log" 2>&1 ||
  { cat "$work/build.log" >&2; fail "docker build failed"; }
say "built $image on $base"

# --- the run: compose.yaml with an override of this test's ------------------
head -c 32 /dev/urandom | od -An -tx1 | tr -d ' \n' >"$work/token"
cat >"$work/run.toml" <<'EOF'
run = "ct"
problem = "pdp10-cluster"
batch_size = 16
actor_batch = 8
max_staleness = 2
checkpoint_every = 10
port = 50051
bind = "0.0.0.0"
log_dir = "/data/runs/ct"
# A small network: the test is about the containers, and CI packs debug builds.
[model]
n_layers = 2
d_model = 32
n_heads = 4
d_ff = 64
EOF
# The test's images, token and network. The test stops the learner itself;
# --max-steps only bounds a run the test lost.
cat >"$work/override.yaml" <<EOF
services:
  learner:
    image: $image
    command: ["learner", "--config", "/config/run.toml", "--auth-token-file", "/run/secrets/caadrl_token", "--resume-if-present", "--max-steps", "1000000"]
    ports: []
    volumes:
      - $work/run.toml:/config/run.toml:ro
  actor:
    image: $image
    command: ["actor", "--learner", "http://learner:50051", "--run", "ct", "--workers", "1", "--auth-token-file", "/run/secrets/caadrl_token"]
networks:
  default:
    internal: true
secrets:
  caadrl_token:
    file: $work/token
EOF
dc up -d --no-build --scale actor=2 >"$work/up.log" 2>&1 || { cat "$work/up.log" >&2; fail "compose up failed"; }
network=$(docker network ls -q --filter "label=com.docker.compose.project=$project" | head -1)
[ -n "$network" ] || fail "compose made no network"
[ "$(docker network inspect -f '{{.Internal}}' "$network")" = true ] || fail "the test network is not internal"
volume=$(docker volume ls -q --filter "label=com.docker.compose.project=$project" | head -1)
runs=$(docker volume inspect -f '{{.Mountpoint}}' "$volume")/runs/ct
mapfile -t actors < <(dc ps -q actor)
[ "${#actors[@]}" = 2 ] || fail "expected 2 actor containers, got ${#actors[@]}"
learner_id=$(dc ps -q learner)
say "learner and 2 actors up on internal network $(docker network inspect -f '{{.Name}}' "$network")"

# The last metrics line's field, from the volume on the host (-1: none yet).
metric() {
  python3 - "$runs/metrics.jsonl" "$1" <<'PY'
import json, sys
try:
    lines = [l for l in open(sys.argv[1]) if l.strip()]
    print(json.loads(lines[-1])[sys.argv[2]])
except (OSError, IndexError, ValueError, KeyError):
    print(-1)
PY
}
# wait_until SECONDS WHAT COMMAND...: polls COMMAND once a second.
wait_until() {
  local limit=$1 what=$2
  shift 2
  local deadline=$((SECONDS + limit))
  until "$@"; do
    [ $SECONDS -lt $deadline ] || fail "$what: not within $limit s (step $(metric step), actors $(metric actors))"
    sleep 1
  done
}
step_at_least() { [ "$(metric step)" -ge "$1" ]; }
actors_are() { [ "$(metric actors)" = "$1" ]; }
both_at_least() { step_at_least "$1" && actors_are 2; }
# The step of the checkpoint in the volume.
checkpoint_step() {
  python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["step"])' "$runs/checkpoint/state.json"
}

# 1. Both actors in, training under way.
wait_until 180 "2 actors training" both_at_least 5
say "1. training with 2 actors: step $(metric step)"

# 2. An actor crashes: SIGKILL to its main process, from the host.
victim=${actors[0]}
pid=$(docker inspect -f '{{.State.Pid}}' "$victim")
before=$(metric step)
kill -KILL "$pid"
restarted() {
  local count running
  read -r count running < <(docker inspect -f '{{.RestartCount}} {{.State.Running}}' "$victim")
  [ "$count" -ge 1 ] && [ "$running" = true ]
}
wait_until 60 "the killed actor restarted by its policy" restarted
wait_until 120 "the restarted actor rejoined and steps went on" both_at_least $((before + 5))
say "2. actor killed (pid $pid), restarted $(docker inspect -f '{{.RestartCount}}' "$victim") time(s), rejoined: step $(metric step)"

# 3. An actor cut off the network, then back.
cut=${actors[1]}
docker network disconnect "$network" "$cut"
before=$(metric step)
one_left() { actors_are 1 && step_at_least $((before + 3)); }
wait_until 150 "the cut-off actor's slot freed while training went on" one_left
say "3. actor cut off: slot freed at step $(metric step)"
docker network connect "$network" "$cut"
before=$(metric step)
wait_until 150 "the reconnected actor rejoined" both_at_least $((before + 3))
say "3. actor reconnected, rejoined: step $(metric step)"

# 4. The learner killed and started again; once both actors train with it,
# stopped by SIGTERM (a checkpoint and summary.json, exit 0). A step budget
# instead raced the actors' reconnection backoff: one actor could fill it alone.
docker kill -s KILL "$learner_id" >/dev/null
saved=$(checkpoint_step)
dc up -d --no-build --no-deps learner >"$work/up.log" 2>&1 || { cat "$work/up.log" >&2; fail "restarting the learner failed"; }
learner_id=$(dc ps -q learner)
# metrics.jsonl still ends with the killed run's lines, at most checkpoint_every
# (10) steps past the checkpoint: only the restarted learner writes saved + 20.
wait_until 300 "both actors training with the restarted learner" both_at_least $((saved + 20))
docker stop -t 60 "$learner_id" >/dev/null
stopped=$(checkpoint_step)
code=$(docker inspect -f '{{.State.ExitCode}}' "$learner_id")
[ "$code" = 0 ] || fail "the learner exited with $code"
log=$(dc logs --no-color learner 2>&1)
grep -q "learner: resumed .* at step $saved" <<<"$log" || fail "the learner's log does not say it resumed at step $saved"
python3 - "$runs" "$stopped" "$saved" <<'PY' || fail "the final run files disagree (above)"
import json, os, sys
runs, stopped, saved = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
s = json.load(open(os.path.join(runs, "summary.json")))
assert s["steps"] == stopped, f"summary.json: {s['steps']} steps, the checkpoint at stop {stopped}"
assert s["steps_this_run"] == stopped - saved, f"resumed at {stopped - s['steps_this_run']}, the checkpoint was {saved}"
rejected = sum(s["rejected"].values())
total = s["trained"] + s["dropped_stale"] + rejected + s["dropped_at_shutdown"]
assert s["received"] == total, f"received {s['received']} != trained + stale + rejected + dropped {total}"
assert len(s["actors"]) >= 2, f"after the restart {len(s['actors'])} actor(s) delivered"
logs = sorted(f for f in os.listdir(runs) if f.endswith(".mcap"))
assert "run.mcap" in logs and any(f.startswith("run-from-step-") for f in logs), f"MCAP logs: {logs}"
print(f"container-test: 4. resumed at step {saved}, stopped at {stopped}; {len(s['actors'])} actors delivered after the restart; "
      f"MCAP logs {logs} in the volume")
print(f"container-test: 5. received {s['received']} = trained {s['trained']} + stale {s['dropped_stale']} "
      f"+ rejected {rejected} + dropped at shutdown {s['dropped_at_shutdown']}")
PY
say "passed"
