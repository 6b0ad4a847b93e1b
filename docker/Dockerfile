# syntax=docker/dockerfile:1
# dino's images, one target per service: router, replay, learner, actor.
#   docker compose build                                   (what docker-compose.yml does)
#   docker build -f docker/Dockerfile --target actor -t dino/actor .
# Debian bookworm and its python3 (3.11). torch is the CPU build: from the PyTorch CPU index
# (build arg TORCH_INDEX), or from a wheel in docker/local/ (docker/local-context.sh --wheel
# puts this machine's there; then TORCH_INDEX="" needs no PyTorch index). TORCH_BUILD=cuda
# takes PyPI's own Linux wheel instead, the CUDA build, for a learner on a GPU (with
# TORCH_INDEX="", so that no +cpu wheel is offered). The images keep no
# compiler, no pip, no apt lists and no pip cache, and run as the unprivileged user dino.
#
# Layers, largest first, are shared: replay, learner and actor all stand on torch-runtime;
# the project's sources are the last, small layer, so a code change rebuilds only that.
ARG DEBIAN=debian:bookworm-slim
ARG TORCH_BUILD=cpu

# --- what every image runs on: python3, tini as PID 1 (it reaps Chromium's children), a user
FROM ${DEBIAN} AS runtime
ENV DEBIAN_FRONTEND=noninteractive LANG=C.UTF-8 PYTHONUNBUFFERED=1 PYTHONDONTWRITEBYTECODE=1
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends python3 tini \
    && rm -rf /var/lib/apt/lists/* /var/cache/apt/* /var/log/apt /var/log/dpkg.log \
    && useradd --create-home --uid 10001 --user-group --shell /usr/sbin/nologin dino \
    && mkdir -p /data/runs && chown dino:dino /data/runs

# --- the dependencies, from pyproject.toml: the venvs are rebuilt only when these lists change
FROM runtime AS requirements
WORKDIR /src
COPY pyproject.toml docker/requirements.py ./
ARG TORCH_BUILD
RUN python3 requirements.py eclipse-zenoh msgpack numpy zstandard > router.txt \
    && python3 requirements.py --torch "$TORCH_BUILD" > torch.txt \
    && python3 requirements.py > all.txt

# --- the router's packages (`dino router` imports no service): Zenoh and the message codec
FROM runtime AS venv-router
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends python3-venv \
    && rm -rf /var/lib/apt/lists/* /var/cache/apt/* \
    && python3 -m venv /opt/dino
ENV PATH=/opt/dino/bin:$PATH PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /src
COPY --from=requirements /src/router.txt ./
RUN --mount=type=bind,source=docker/local,target=/local \
    if [ -f /local/ca-bundle.pem ]; then export PIP_CERT=/local/ca-bundle.pem; fi \
    && pip install -r router.txt

# --- the services' packages: torch's CPU build (pinned as +cpu: the CUDA build never matches;
# TORCH_BUILD=cuda, PyPI's), without its C++ headers, C++ tests and protoc, which only
# building extensions needs
FROM venv-router AS venv-torch
ARG TORCH_INDEX=https://download.pytorch.org/whl/cpu
COPY --from=requirements /src/torch.txt /src/all.txt ./
RUN --mount=type=bind,source=docker/local,target=/local \
    if [ -f /local/ca-bundle.pem ]; then export PIP_CERT=/local/ca-bundle.pem; fi \
    && pip install --find-links /local ${TORCH_INDEX:+--extra-index-url "$TORCH_INDEX"} -r torch.txt \
    && pip install -r all.txt \
    && torch=$(python3 -c 'import importlib.util as u; print(u.find_spec("torch").submodule_search_locations[0])') \
    && rm -rf "$torch/include" "$torch/test" \
    && find "$torch/bin" -type f ! -name torch_shm_manager -delete
# The build asked for and no other: a +cpu wheel also meets the cuda build's pin.
ARG TORCH_BUILD
RUN python3 -c 'import sys, torch; cuda = torch.version.cuda is not None; \
sys.exit(0 if cuda == (sys.argv[1] == "cuda") else f"torch {torch.__version__} is not its {sys.argv[1]} build \
(TORCH_BUILD=cuda needs TORCH_INDEX=, no torch wheel in docker/local/, and --no-cache after a build \
that had one)")' "$TORCH_BUILD"

# --- the project itself: sources only
FROM scratch AS app
COPY docker/dino /app/bin/dino
COPY docker/healthcheck.py /app/bin/dino-healthcheck
COPY pyproject.toml /app/
COPY proto /app/proto
COPY actor /app/actor
COPY replay /app/replay
COPY learner /app/learner
COPY cli /app/cli
COPY report /app/report
COPY bench /app/bench

# No pip, no venv tooling in what runs (a plain COPY of /opt/dino would be re-hashed, 1.3 GB,
# on every build; taking the build stage as the base and removing the tools is instant).
FROM venv-torch AS torch-runtime
RUN pip uninstall -q -y pip setuptools \
    && apt-get purge -y -q python3-venv python3.11-venv python3-pip-whl python3-setuptools-whl \
    && rm -rf /src /var/cache/apt/* /var/log/apt /var/log/dpkg.log
ENV PATH=/app/bin:/opt/dino/bin:$PATH PYTHONPATH=/app DINO_RUNS_DIR=/data/runs
WORKDIR /data

# --- the four images
FROM venv-router AS router
RUN pip uninstall -q -y pip setuptools \
    && apt-get purge -y -q python3-venv python3.11-venv python3-pip-whl python3-setuptools-whl \
    && rm -rf /src /var/cache/apt/* /var/log/apt /var/log/dpkg.log
COPY --from=app /app/bin /app/bin
COPY --from=app /app/proto /app/proto
COPY --from=app /app/cli /app/cli
ENV PATH=/app/bin:/opt/dino/bin:$PATH PYTHONPATH=/app DINO_LISTEN=tcp/0.0.0.0:7447
WORKDIR /data
USER 10001:10001
EXPOSE 7447
HEALTHCHECK --interval=30s --timeout=5s --start-period=20s CMD ["dino-healthcheck", "listening", "7447"]
ENTRYPOINT ["/usr/bin/tini", "--"]
CMD ["dino", "router"]

FROM torch-runtime AS replay
COPY --from=app /app /app
USER 10001:10001
HEALTHCHECK --interval=30s --timeout=5s --start-period=60s CMD ["dino-healthcheck", "connected", "7447"]
ENTRYPOINT ["/usr/bin/tini", "--"]
CMD ["dino", "replay"]

FROM torch-runtime AS learner
COPY --from=app /app /app
USER 10001:10001
HEALTHCHECK --interval=30s --timeout=5s --start-period=60s CMD ["dino-healthcheck", "connected", "7447"]
ENTRYPOINT ["/usr/bin/tini", "--"]
CMD ["dino", "learner"]

FROM torch-runtime AS actor
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends chromium chromium-driver \
    && rm -rf /var/lib/apt/lists/* /var/cache/apt/* /var/log/apt /var/log/dpkg.log \
        /usr/share/doc/* /usr/share/man/* /usr/share/locale/* /usr/share/icons/* \
    && find /usr/lib/chromium/locales -type f ! -name 'en-US.pak' -delete
COPY --from=app /app /app
USER 10001:10001
HEALTHCHECK --interval=30s --timeout=5s --start-period=90s CMD ["dino-healthcheck", "connected", "7447", "process", "chromium"]
ENTRYPOINT ["/usr/bin/tini", "--"]
# The id is the container's hostname: unique among replicas, and the same when the container
# is started again (its pid need not be: a health check may run first).
CMD ["sh", "-c", "DINO_ID=\"${DINO_ID:-$(hostname)}\" exec dino actor"]
