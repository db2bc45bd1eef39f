# The antishuffle services on the host's vcan0 (create it first: sudo docker/setup-vcan.sh).
#
#     docker compose -f docker/compose.yaml up -d ecu          # healthy once it transmits
#     docker compose -f docker/compose.yaml run --rm plant     # the paper scenario, realtime
#     docker compose -f docker/compose.yaml stop ecu           # SIGTERM: final frame, exit 0
#
# Host networking: SocketCAN interfaces live in the host's network namespace.  config/ of
# the checkout is mounted read-only at /app/config; results go to the volume "out"
# (/app/out).  The commands are those the VM test runs (scripts/vm/guest_run.py).
# Optional telemetry hub: --profile telemetry (service zenoh-router, loopback only).

x-antishuffle: &antishuffle
  build:
    context: ..
    dockerfile: docker/Dockerfile
  image: antishuffle:latest
  network_mode: host
  volumes:
    - type: bind
      source: ../config
      target: /app/config
      read_only: true
    - type: volume
      source: out
      target: /app/out

services:
  ecu:
    <<: *antishuffle
    command: ["antishuffle", "ecu", "--config", "/app/config/services/ecu-socketcan.toml",
              "--stats-json", "/app/out/ecu-stats.json", "--log", "/app/out/ecu.blf"]
    healthcheck:
      test: ["CMD", "python", "/app/healthcheck.py", "--config", "/app/config/services/ecu-socketcan.toml",
             "ASC_TorqueComp"]
      interval: 10s
      timeout: 10s
      start_period: 60s
      retries: 3
    stop_signal: SIGTERM
    stop_grace_period: 30s
    restart: on-failure

  plant:
    <<: *antishuffle
    command: ["antishuffle", "plant", "--config", "/app/config/services/plant-socketcan.toml",
              "--scenario", "/app/config/scenarios/paper.toml", "--ecu-config", "/app/config/ecu.toml",
              "--pacing", "realtime", "--json", "/app/out/metrics.json",
              "--stats-json", "/app/out/plant-stats.json", "--log", "/app/out/plant.blf"]
    healthcheck:
      test: ["CMD", "python", "/app/healthcheck.py", "--config", "/app/config/services/plant-socketcan.toml",
             "ESC_WheelSpeedFront"]
      interval: 10s
      timeout: 10s
      start_period: 60s
      retries: 3
    depends_on:
      ecu:
        condition: service_healthy
    stop_signal: SIGTERM
    restart: "no"

  zenoh-router:
    <<: *antishuffle
    profiles: ["telemetry"]
    volumes:
      - type: bind
        source: ../config
        target: /app/config
        read_only: true
    command: ["python", "/app/zenoh-router.py", "/app/config/zenoh/router.json5"]
    healthcheck:
      test: ["CMD", "python", "-c", "import socket; socket.create_connection(('127.0.0.1', 7447), 2).close()"]
      interval: 10s
      timeout: 5s
      start_period: 30s
      retries: 3
    stop_signal: SIGTERM
    restart: on-failure

volumes:
  out: {}
