# TLS overlay: mutual TLS between the router and every pdmp service.
#   docker/tls/make-certs.sh docker/tls/certs          # once: a CA + one certificate per service
#   docker compose -f docker/compose.yaml -f docker/compose.tls.yaml up --build
# Each service mounts only its own certificate directory as /certs (see docs/security.md); the
# router listens on tls/0.0.0.0:7447 only, so plain-TCP and certificate-less peers are refused.
x-tls-env: &tls-env
  PDMP_ZENOH_CONNECT: tls/router:7447
  PDMP_ZENOH_CONFIG: /config/zenoh-tls-client.json5

services:
  router:
    command: ["-c", "/config/zenoh-tls-router.json5"]
    volumes:
      - ./zenoh-tls-router.json5:/config/zenoh-tls-router.json5:ro
      - ./tls/certs/router:/certs:ro

  sensor:
    environment: *tls-env
    volumes:
      - ./zenoh-tls-client.json5:/config/zenoh-tls-client.json5:ro
      - ./tls/certs/sensor:/certs:ro

  map-trainer:
    environment: *tls-env
    volumes:
      - ./zenoh-tls-client.json5:/config/zenoh-tls-client.json5:ro
      - ./tls/certs/map-trainer:/certs:ro

  sampler:
    environment: *tls-env
    volumes:
      - ./zenoh-tls-client.json5:/config/zenoh-tls-client.json5:ro
      - ./tls/certs/sampler:/certs:ro

  planner-1:
    environment: *tls-env
    volumes:
      - ./zenoh-tls-client.json5:/config/zenoh-tls-client.json5:ro
      - ./tls/certs/planner-1:/certs:ro

  planner-2:
    environment: *tls-env
    volumes:
      - ./zenoh-tls-client.json5:/config/zenoh-tls-client.json5:ro
      - ./tls/certs/planner-2:/certs:ro
