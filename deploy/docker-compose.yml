# warpzone on one workstation: replay server, learner, N actors, a continuous evaluator and
# (profile `tensorboard`) TensorBoard, on a private network.
#
#   scripts/setup.sh --no-build              # fetches the ROM into .assets/ (mounted below)
#   cd deploy && docker compose up --build   # trains with the ddqn-1-1 preset
#   docker compose up --scale actor=8        # more actors; each names itself after its container
#   docker compose --profile tensorboard up  # also TensorBoard on 127.0.0.1:6006
#   docker compose --profile monitoring up   # also Prometheus on 127.0.0.1:9090, scraping
#                                            # every component (deploy/prometheus/)
#   docker compose run --rm certs && \
#   WARPZONE_PRESET=ppo-tiles-1-1 docker compose up -d --no-deps learner actor evaluator
#                                            # PPO: actors stream to the learner, no replay
#
# Services talk TLS and demand a token: the one-shot `certs` service makes a CA, a server
# certificate for the service names and a random token into the `secrets` volume once (kept
# on later runs), and every service reads them from there. To call the published ports from
# the host: `docker compose run --rm --entrypoint cat certs /secrets/ca.pem > ca.pem` (and
# /secrets/token), then WARPZONE_TLS_CA=ca.pem WARPZONE_TOKEN_FILE=token.
#
# Settings (environment or deploy/.env): WARPZONE_PRESET (default ddqn-1-1), WARPZONE_ACTORS
# (epsilon spread, default 4), WARPZONE_ASSETS (folder with super-mario-bros.nes), WARPZONE_IMAGE, WARPZONE_BASE_IMAGE and
# WARPZONE_BUILDER_IMAGE (see deploy/base/make-images.sh for machines without a registry),
# WARPZONE_CARGO_PROFILE (default release; the compose test uses image-test).
# GPU learner: add -f docker-compose.gpu.yml. Ports are published on 127.0.0.1 only.
#
# The file uses the Compose Specification without a `version` key, which both `docker compose`
# (v2) and docker-compose 1.27+ read.

x-build: &build
  context: ..
  dockerfile: deploy/Dockerfile
  args:
    BASE_IMAGE: ${WARPZONE_BASE_IMAGE:-debian:bookworm-slim}
    BUILDER_IMAGE: ${WARPZONE_BUILDER_IMAGE:-rust:1.95-bookworm}
    TORCH_FLAVOUR: ${WARPZONE_TORCH_FLAVOUR:-cpu}
    CARGO_PROFILE: ${WARPZONE_CARGO_PROFILE:-release}
  target: runtime

x-env: &env
  WARPZONE_PRESET: ${WARPZONE_PRESET:-ddqn-1-1}
  WARPZONE_ROM: /assets/super-mario-bros.nes
  WARPZONE_TOKEN_FILE: /secrets/token
  WARPZONE_TLS_CA: /secrets/ca.pem
  WARPZONE_TLS_CERT: /secrets/server.pem
  WARPZONE_TLS_KEY: /secrets/server.key
  RUST_LOG: ${RUST_LOG:-info}

# The learner and the evaluator also hold the evaluators' token: only they exchange
# evaluation reports (which choose best.safetensors). On one Docker host every container
# could read the volume anyway; Kubernetes keeps it in a Secret of its own.
x-eval-env: &eval-env
  <<: *env
  WARPZONE_EVAL_TOKEN_FILE: /secrets/evaluators/eval-token

x-warpzone: &warpzone
  image: ${WARPZONE_IMAGE:-warpzone:latest}
  environment: *env
  volumes:
    - ${WARPZONE_ASSETS:-../.assets}:/assets:ro
    - secrets:/secrets:ro
  networks: [warpzone]
  stop_grace_period: 30s

services:
  certs:
    image: ${WARPZONE_IMAGE:-warpzone:latest}
    # Built like the others (one image), so `up` never tries to pull it from a registry.
    build: *build
    command:
      - certs
      - --out=/secrets
      - --host=replay-server
      - --host=learner
    volumes:
      - secrets:/secrets
    network_mode: none

  replay-server:
    <<: *warpzone
    build: *build
    command:
      - replay-server
      - --listen=0.0.0.0:50051
      - --metrics-listen=0.0.0.0:9101
      - --checkpoint-dir=/data/replay
    volumes:
      - ${WARPZONE_ASSETS:-../.assets}:/assets:ro
      - secrets:/secrets:ro
      - replay-data:/data
    ports:
      - "127.0.0.1:${WARPZONE_REPLAY_PORT:-50051}:50051"
    depends_on:
      certs:
        condition: service_completed_successfully
    healthcheck:
      # Generous timeouts: a probe starts a process that loads libtorch, which takes seconds
      # on a loaded 2-core machine.
      test: ["CMD", "warpzone", "health", "--timeout=8", "127.0.0.1:50051"]
      interval: 5s
      timeout: 10s
      retries: 12
      start_period: 10s
    restart: unless-stopped

  learner:
    <<: *warpzone
    environment: *eval-env
    command:
      - learner
      - --listen=0.0.0.0:50052
      - --replay-addr=https://replay-server:50051
      - --metrics-listen=0.0.0.0:9102
      - --run-dir=/runs/learner
      - --resume
    volumes:
      - ${WARPZONE_ASSETS:-../.assets}:/assets:ro
      - secrets:/secrets:ro
      - runs:/runs
    ports:
      - "127.0.0.1:${WARPZONE_LEARNER_PORT:-50052}:50052"
    depends_on:
      replay-server:
        condition: service_healthy
    healthcheck:
      # Generous timeouts: a probe starts a process that loads libtorch, which takes seconds
      # on a loaded 2-core machine.
      test: ["CMD", "warpzone", "health", "--timeout=8", "127.0.0.1:50052"]
      interval: 5s
      timeout: 10s
      retries: 12
      start_period: 20s
    restart: unless-stopped

  actor:
    <<: *warpzone
    command:
      - actor
      - --replay-addr=https://replay-server:50051
      - --learner-addr=https://learner:50052
      - --index=auto
      - --actors=${WARPZONE_ACTORS:-4}
      # Scraped on the compose network only; scaled actors all listen on the same port.
      - --metrics-listen=0.0.0.0:9103
    depends_on:
      learner:
        condition: service_healthy
    restart: unless-stopped

  evaluator:
    <<: *warpzone
    environment: *eval-env
    command:
      - eval
      - --from=https://learner:50052
      - --continuous=${WARPZONE_EVAL_EVERY:-20}
      - --episodes=${WARPZONE_EVAL_EPISODES:-5}
      - --out=/runs/eval
      - --metrics-listen=0.0.0.0:9104
    volumes:
      - ${WARPZONE_ASSETS:-../.assets}:/assets:ro
      - secrets:/secrets:ro
      - runs:/runs
    depends_on:
      learner:
        condition: service_healthy
    restart: unless-stopped

  tensorboard:
    profiles: [tensorboard]
    image: ${WARPZONE_TENSORBOARD_IMAGE:-warpzone-tensorboard:latest}
    build:
      context: ..
      dockerfile: deploy/Dockerfile
      target: tensorboard
      args:
        BASE_IMAGE: ${WARPZONE_BASE_IMAGE:-debian:bookworm-slim}
        BUILDER_IMAGE: ${WARPZONE_BUILDER_IMAGE:-rust:1.95-bookworm}
    command: ["--logdir=/runs", "--host=0.0.0.0", "--port=6006"]
    volumes:
      - runs:/runs:ro
    ports:
      - "127.0.0.1:${WARPZONE_TENSORBOARD_PORT:-6006}:6006"
    networks: [warpzone]
    restart: unless-stopped

  prometheus:
    profiles: [monitoring]
    image: ${WARPZONE_PROMETHEUS_IMAGE:-warpzone-prometheus:latest}
    build:
      context: prometheus
      args:
        BASE_IMAGE: ${WARPZONE_BASE_IMAGE:-debian:bookworm-slim}
    volumes:
      - prometheus-data:/prometheus
    ports:
      - "127.0.0.1:${WARPZONE_PROMETHEUS_PORT:-9090}:9090"
    networks: [warpzone]
    restart: unless-stopped

networks:
  warpzone:
    # Services talk among themselves; the host reaches them only through the published
    # loopback ports.
    driver: bridge

volumes:
  secrets:
  replay-data:
  runs:
  prometheus-data:
