# The run the learner trains: deploy/run.toml, verbatim (.ci/run checks
# that the two agree). Change both, then `kubectl rollout restart
# statefulset/caadrl-learner -n caadrl` (the learner resumes its checkpoint).
apiVersion: v1
kind: ConfigMap
metadata:
  name: caadrl-run
  namespace: caadrl
data:
  run.toml: |
    # The run a deployment trains (every field a `learner` flag of the same name;
    # `learner --help` explains each). The learner writes the effective config to
    # LOG_DIR/run.toml.
    run = "default"
    problem = "pdp20-cluster"
    batch_size = 64
    actor_batch = 32
    max_steps = 20000
    max_staleness = 2
    checkpoint_every = 50
    port = 50051
    bind = "0.0.0.0"
    log_dir = "/data/runs/default"
    episode_sampling = 0.1
