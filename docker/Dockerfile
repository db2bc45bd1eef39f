# syntax=docker/dockerfile:1
# The antishuffle services (ECU, plant simulator) in one image.  Build from the checkout:
#
#     docker compose -f docker/compose.yaml build        (context: the repository root)
#
# SocketCAN needs the host's vcan0 (docker/setup-vcan.sh) and host networking
# (docker/compose.yaml).  The install step is docker/install.sh, the same script that
# scripts/vm/run-vm-test runs into the VM test's image.
FROM python:3.11-slim-bookworm

# NUMBA_CACHE_DIR: the service user cannot write into the installed package, where numba
# keeps its cache by default (its cache=True functions then fail to load at all); the
# warm-up below fills it at build time.
ENV PYTHONUNBUFFERED=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PATH=/opt/antishuffle/bin:$PATH \
    NUMBA_CACHE_DIR=/tmp/numba-cache

# What `pip install .` needs of the checkout (scripts/vm/run-vm-test copies the same set).
COPY pyproject.toml README.md /src/
COPY antishuffle /src/antishuffle
COPY ecu /src/ecu
COPY plant_sim /src/plant_sim
COPY dbc /src/dbc
COPY config /src/config
COPY scripts/in-private-netns /src/scripts/in-private-netns
COPY docker/install.sh /src/docker/install.sh
RUN sh /src/docker/install.sh /src /opt/antishuffle && rm -rf /src

# The shipped config as a default; compose mounts the checkout's config/ over it, read-only.
COPY config /app/config
COPY docker/healthcheck.py docker/zenoh-router.py /app/
RUN useradd --system --uid 10001 --home-dir /app --no-create-home --shell /usr/sbin/nologin antishuffle \
    && mkdir /app/out && chown antishuffle: /app/out
# The numba kernels compiled into NUMBA_CACHE_DIR now (10-30 s), for the service user: no
# service compiles on its start (on a host with another CPU they run the reference backend
# and say so; `antishuffle warmup` in the container builds them there).
RUN antishuffle warmup && chown -R antishuffle: "$NUMBA_CACHE_DIR"
USER antishuffle
WORKDIR /app
VOLUME /app/out

# Healthy while ASC_TorqueComp is on the bus: the ECU runs its 20 ms task and transmits.
HEALTHCHECK --interval=10s --timeout=10s --start-period=60s --retries=3 \
    CMD ["python", "/app/healthcheck.py", "--config", "/app/config/services/ecu-socketcan.toml", "ASC_TorqueComp"]
STOPSIGNAL SIGTERM
CMD ["antishuffle", "ecu", "--config", "/app/config/services/ecu-socketcan.toml"]
