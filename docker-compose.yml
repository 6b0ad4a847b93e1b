# dino as containers: a Zenoh router, the replay, the learner and N actors.
#   docker compose up -d                      train with the services' defaults (1 actor)
#   docker compose up -d --scale actor=3      3 actors (or DINO_ACTORS=3 docker compose up -d)
#   docker compose logs -f learner            the learner's throughput lines
#   docker compose down                       stop; the runs volume (metrics, checkpoints,
#                                             replay snapshots) stays for the next `up`
# Credentials: the router lets in only this stack's services, each limited to its own keys
# (proto/access.py). Make them once, before the first `up` (the containers run as 10001):
#   python3 -m cli secrets --dir docker/secrets --host compose --owner 10001
# The actors connect to their own host's router (host-router, on the network actors alone),
# which is linked to the run's router: a weights broadcast crosses to a host once, however
# many actors it runs.
# Several machines: the router, replay and learner on one (DINO_ROUTER_BIND=0.0.0.0, TCP 7447
# open), actors elsewhere, with their host's router linked to it:
#   DINO_ROUTER=tcp/<that machine>:7447 docker compose up -d --no-deps --scale actor=N host-router actor
# with docker/secrets/hosts/compose/ copied from the router's machine (or DINO_SECRETS=<its
# folder>).
# Every setting is an environment variable: set it in the shell or in .env. Each flag of a
# service (`dino learner --help`, ...) is read from the DINO_<FLAG> variable listed under that
# service when it is set, and keeps the service's own default when not; DINO_PRESET=paper
# gives the paper's hyperparameters. The replay and the learner go on
# with the run from the snapshot and checkpoint on the runs volume where there are some
# (DINO_RESUME=auto), after `down` / `up` as after a restart; DINO_RESUME=no starts afresh.
name: ${DINO_PROJECT:-dino}

x-build: &build
  context: .
  dockerfile: docker/Dockerfile
  args:
    # The PyTorch CPU wheel index; "" when docker/local/ holds the wheel (docker/local-context.sh).
    TORCH_INDEX: ${DINO_TORCH_INDEX-https://download.pytorch.org/whl/cpu}

x-service: &service
  restart: ${DINO_RESTART:-unless-stopped}
  depends_on: [router]  # start order only: every client waits for the router by itself
  stop_grace_period: 15s
  healthcheck: &healthcheck
    test: ["CMD", "dino-healthcheck", "connected", "7447"]
    interval: 30s
    timeout: 5s
    retries: 3
    start_period: 60s

services:
  router:
    build: {<<: *build, target: router}
    image: ${DINO_IMAGE_PREFIX:-dino/}router:${DINO_TAG:-latest}
    restart: ${DINO_RESTART:-unless-stopped}
    # Beside users, what the hosts' routers (router.compose) may do: what their actors may.
    secrets: [users, {source: host_users, target: hosts/compose/users}]
    networks:
      default: {aliases: [central]}  # the name the hosts' routers reach it by
    environment:
      - DINO_LISTEN=tcp/0.0.0.0:7447
      - DINO_RUN=${DINO_RUN:-dino}
      - DINO_USERS=/run/secrets/users
      - DINO_LOG_LEVEL=${DINO_LOG_LEVEL:-INFO}
    ports:
      # Actors on other machines connect here: set DINO_ROUTER_BIND=0.0.0.0 (and open the port).
      - "${DINO_ROUTER_BIND:-127.0.0.1}:${DINO_ROUTER_PORT:-7447}:7447"
    healthcheck:
      <<: *healthcheck
      test: ["CMD", "dino-healthcheck", "listening", "7447"]
      start_period: 20s

  host-router:
    # This host's router, linked to the run's (DINO_ROUTER, as the others' --router). It lets
    # in the actors alone, on the network actors, where it is router too; it listens there
    # only, never where its link leaves, which it would otherwise take an actor for.
    build: {<<: *build, target: router}
    image: ${DINO_IMAGE_PREFIX:-dino/}router:${DINO_TAG:-latest}
    restart: ${DINO_RESTART:-unless-stopped}
    depends_on: [router]  # start order only: it links to the run's router once that is up
    secrets: [host_users, host_router]
    environment:
      - DINO_CONNECT=${DINO_ROUTER:-tcp/central:7447}
      - DINO_LISTEN=tcp/local-router:7447
      - DINO_RUN=${DINO_RUN:-dino}
      - DINO_USERS=/run/secrets/host_users
      - DINO_CREDENTIALS=/run/secrets/host_router
      - DINO_LOG_LEVEL=${DINO_LOG_LEVEL:-INFO}
    networks:
      default: {}
      actors: {aliases: [router, local-router]}
    healthcheck:
      <<: *healthcheck
      test: ["CMD", "dino-healthcheck", "connected", "7447"]
      start_period: 20s

  replay:
    <<: *service
    build: {<<: *build, target: replay}
    image: ${DINO_IMAGE_PREFIX:-dino/}replay:${DINO_TAG:-latest}
    stop_grace_period: 60s  # it writes its snapshot on SIGTERM: 3.2 GB at 500,000 transitions
    secrets: [replay]
    environment:
      - DINO_ROUTER=${DINO_ROUTER:-tcp/router:7447}
      - DINO_RUN=${DINO_RUN:-dino}
      - DINO_CREDENTIALS=/run/secrets/replay
      - DINO_RUNS_DIR=/data/runs
      - DINO_LOG_LEVEL=${DINO_LOG_LEVEL:-INFO}
      - DINO_PRESET
      - DINO_SHARD=0
      - DINO_SHARDS=${DINO_REPLAY_SHARDS:-1}
      - DINO_LOG_FLUSH_S
      - DINO_LOG_MAX_MB
      - DINO_CAPACITY
      - DINO_MIN_SIZE
      - DINO_SAMPLES_PER_INSERT
      - DINO_RATE_TOLERANCE
      - DINO_PRIORITIZED
      - DINO_ALPHA
      - DINO_SNAPSHOT_INTERVAL_S
      - DINO_RESUME=${DINO_RESUME:-auto}
      - DINO_STATS_INTERVAL_S
      - DINO_SHM_MB
      - DINO_SEED
      - DINO_ROUTER_TIMEOUT_S
    volumes:
      - runs:/data/runs

  replay-1:
    # The replay's second shard: DINO_REPLAY_SHARDS=2 docker compose --profile shards up.
    # A third is one more service like this one (DINO_SHARD=2) and DINO_REPLAY_SHARDS=3.
    extends: {service: replay}
    profiles: [shards]
    environment:
      - DINO_SHARD=1

  learner:
    <<: *service
    build: {<<: *build, target: learner}
    image: ${DINO_IMAGE_PREFIX:-dino/}learner:${DINO_TAG:-latest}
    secrets: [learner]
    environment:
      - DINO_ROUTER=${DINO_ROUTER:-tcp/router:7447}
      - DINO_RUN=${DINO_RUN:-dino}
      - DINO_CREDENTIALS=/run/secrets/learner
      - DINO_RUNS_DIR=/data/runs
      - DINO_LOG_LEVEL=${DINO_LOG_LEVEL:-INFO}
      - DINO_PRESET
      - DINO_ALGO
      - DINO_LOG_INTERVAL_S
      - DINO_REPLAY_SHARDS
      - DINO_EVAL_INTERVAL_S
      - DINO_EVAL_EPISODES
      - DINO_EVAL_SEED
      - DINO_EVAL_MAX_STEPS
      - DINO_EVAL_TIMEOUT_S
      - DINO_DUELING
      - DINO_N_ACTIONS
      - DINO_BATCH_SIZE
      - DINO_LR
      - DINO_GAMMA
      - DINO_N_STEP
      - DINO_BETA
      - DINO_PRIORITY_EPS
      - DINO_LOSS
      - DINO_MAX_GRAD_NORM
      - DINO_TARGET_SYNC
      - DINO_EPSILON_START
      - DINO_EPSILON_FINAL
      - DINO_EXPLORE_STEPS
      - DINO_WEIGHTS_EVERY
      - DINO_PREFETCH
      - DINO_BATCHES_PER_REQUEST
      - DINO_CHECKPOINT_EVERY
      - DINO_CHECKPOINT_INTERVAL_S
      - DINO_TOTAL_ENV_STEPS
      - DINO_RESUME=${DINO_RESUME:-auto}
      - DINO_DEVICE
      - DINO_TORCH_THREADS
      - DINO_SHM_MB
      - DINO_SEED
      - DINO_ROUTER_TIMEOUT_S
    volumes:
      - runs:/data/runs

  actor:
    <<: *service
    build: {<<: *build, target: actor}
    image: ${DINO_IMAGE_PREFIX:-dino/}actor:${DINO_TAG:-latest}
    # Each replica is one headless Chromium, about one core. `--scale actor=N` overrides this.
    deploy:
      replicas: ${DINO_ACTORS:-1}
    # No DINO_ID: each replica's id is its container's hostname (the image's default),
    # unique in the run and the same when that container starts again.
    secrets: [actor]
    depends_on: [host-router]
    networks: [actors]
    environment:
      - DINO_ROUTER=tcp/router:7447  # on the network actors: this host's router
      - DINO_RUN=${DINO_RUN:-dino}
      - DINO_CREDENTIALS=/run/secrets/actor
      - DINO_LOG_LEVEL=${DINO_LOG_LEVEL:-INFO}
      - DINO_PRESET
      - DINO_MAX_STEPS
      - DINO_N_ACTIONS
      - DINO_DUELING
      - DINO_FRAME_SKIP
      - DINO_CHUNK_STEPS
      - DINO_REPLAY_SHARDS
      - DINO_UNACKED_MB
      - DINO_EPSILON
      - DINO_TRANSPORT
      - DINO_SHM_MB
      - DINO_SEED
      - DINO_ROUTER_TIMEOUT_S
    healthcheck:
      <<: *healthcheck
      test: ["CMD", "dino-healthcheck", "connected", "7447", "process", "chromium"]
      start_period: 90s

volumes:
  runs:

networks:
  actors:  # the actors and their host's router, nothing else

secrets:
  users: {file: "${DINO_SECRETS:-./docker/secrets}/users"}
  replay: {file: "${DINO_SECRETS:-./docker/secrets}/replay"}
  learner: {file: "${DINO_SECRETS:-./docker/secrets}/learner"}
  actor: {file: "${DINO_SECRETS:-./docker/secrets}/hosts/compose/actor"}
  host_users: {file: "${DINO_SECRETS:-./docker/secrets}/hosts/compose/users"}
  host_router: {file: "${DINO_SECRETS:-./docker/secrets}/hosts/compose/router"}
