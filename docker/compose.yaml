# The pdmp system: zenoh router, sensor feeder, map-trainer, sampler and two planners.
#   docker compose -f docker/compose.yaml up --build          (CPU)
#   docker compose -f docker/compose.yaml -f docker/compose.cuda.yaml up --build   (sampler on a GPU)
# Every pdmp service runs in zenoh client mode against the router; configuration by environment.
name: pdmp

x-pdmp-env: &pdmp-env
  PDMP_ZENOH_MODE: client
  PDMP_ZENOH_CONNECT: tcp/router:7447
  PDMP_NO_MULTICAST_SCOUTING: "1"
  PDMP_NAMESPACE: ${PDMP_NAMESPACE:-default}
  PDMP_ROBOTS: ${PDMP_ROBOTS:-panda}
  PDMP_SCENES: ${PDMP_SCENES:-divider,cupboard,lab}
  PDMP_STATS_PERIOD: "1.0"

# healthcheck timing: `pdmp request stats` listens 3 s for the service's stats (published every
# second) and exits 0 when it heard them without a problem (docs/deploy.md)
x-health: &health
  interval: 30s
  timeout: 25s
  retries: 3
  start_period: 180s

x-pdmp: &pdmp
  image: pdmp:cpu
  build:
    context: ..
    dockerfile: docker/Dockerfile.cpu
  restart: unless-stopped
  depends_on: [router]
  stop_grace_period: 15s

services:
  router:
    image: eclipse/zenoh:1.10.2
    restart: unless-stopped
    command: ["--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting"]
    ports:
      - "7447:7447"

  sensor:
    <<: *pdmp
    environment:
      <<: *pdmp-env
    command: ["serve", "sensor", "--period", "30"]
    healthcheck:
      <<: *health
      test: ["CMD", "pdmp", "request", "stats", "--service", "sensor", "--wait", "3"]

  map-trainer:
    <<: *pdmp
    environment:
      <<: *pdmp-env
      PDMP_STATE_DIR: /state
    volumes:
      - map-state:/state
    command: ["serve", "map-trainer"]
    healthcheck:
      <<: *health
      test: ["CMD", "pdmp", "request", "stats", "--service", "map-trainer", "--wait", "3"]

  sampler:
    <<: *pdmp
    environment:
      <<: *pdmp-env
    command: ["serve", "sampler", "--device", "auto"]
    healthcheck:
      <<: *health
      test: ["CMD", "pdmp", "request", "stats", "--service", "sampler", "--wait", "3"]

  planner-1:
    <<: *pdmp
    environment:
      <<: *pdmp-env
      PDMP_INSTANCE: planner-1
      PDMP_CONCURRENCY: "2"
    command: ["serve", "planner"]
    healthcheck:
      <<: *health
      test: ["CMD", "pdmp", "request", "stats", "--service", "planner", "--instance", "planner-1", "--wait", "3"]

  planner-2:
    <<: *pdmp
    environment:
      <<: *pdmp-env
      PDMP_INSTANCE: planner-2
      PDMP_CONCURRENCY: "2"
    command: ["serve", "planner"]
    healthcheck:
      <<: *health
      test: ["CMD", "pdmp", "request", "stats", "--service", "planner", "--instance", "planner-2", "--wait", "3"]

volumes:
  map-state: {}
