# One host, gRPC between containers: a learner and a scalable actor service.
#   openssl rand -hex 32 > deploy/token            # the shared auth token
#   docker compose -p caadrl -f deploy/compose.yaml up --build --scale actor=3
# Checkpoints and MCAP logs land in the `runs` volume (runs/default in it).
# (No top-level `name:`: docker-compose 1.x, Debian's, refuses it; give -p.)
# deploy/container-test.sh runs this file with an override of its own.
services:
  learner:
    build:
      context: ..
      dockerfile: deploy/Dockerfile
    image: caadrl:latest
    command: ["learner", "--config", "/config/run.toml", "--auth-token-file", "/run/secrets/caadrl_token", "--resume-if-present"]
    ports: ["50051:50051"]
    volumes:
      - runs:/data
      - ./run.toml:/config/run.toml:ro
    secrets: [caadrl_token]
    # SIGTERM: the learner checkpoints, closes its MCAP log and exits 0.
    stop_grace_period: 60s
  actor:
    image: caadrl:latest
    command: ["actor", "--learner", "http://learner:50051", "--workers", "2", "--auth-token-file", "/run/secrets/caadrl_token"]
    secrets: [caadrl_token]
    depends_on: [learner]
    # A lost learner is retried with backoff; restart only covers crashes.
    restart: on-failure
    stop_grace_period: 30s
volumes:
  runs: {}
secrets:
  caadrl_token:
    file: ./token
