# The emulator and the client as separate containers on a private network.
#
#   docker compose -f docker/compose.yaml up --build                 # registry: official base
#   BASE_IMAGE=$(docker/build-base-image.sh) docker/build-wheelhouse.sh \
#       && docker compose -f docker/compose.yaml up --build          # no registry: local base
#
# `up` starts `emulator` (the lesson's double integrator, virtual clock) and `client` (the
# lesson's sweep against it by service name), which prints the table and exits; stop the
# emulator with Ctrl-C, or add `--exit-code-from client`. Everything is on one network marked
# `internal: true`: no container can reach anything outside it, and nothing is published.
# Works with `docker compose` (v2) and `docker-compose` (1.29). See docker/README.md.
#
# Profiles: `arms` adds `wxai`, a second arm (MuJoCo WidowX AI, realtime clock) of its own name;
# `test` adds `wxai` and `test` (the in-network compose tests); `rerun` adds the viewer.
# Several identical arms: `--scale emulator=N` (each replica its own address, same service
# name); several different ones: copy `wxai` under another name.

x-images: &build
  context: .
  dockerfile: Dockerfile
  args:
    BASE_IMAGE: ${BASE_IMAGE:-python:3.11-slim-bookworm}

x-emulator: &emulator
  image: inerve-hil/emulator:${IMAGE_TAG:-local}
  build:
    <<: *build
    target: emulator
  init: true
  stop_grace_period: 5s
  healthcheck:
    test: ["CMD", "python", "/usr/local/bin/inerve-healthcheck"]
    interval: 2s
    timeout: 3s
    retries: 5
    start_period: 20s

services:
  emulator:
    <<: *emulator
    environment:
      PLANT: ${PLANT:-double-integrator}
      CLOCK: ${CLOCK:-virtual}
      LATENCY_MS: ${LATENCY_MS:-}
      JITTER_MS: ${JITTER_MS:-}
      LOSS_PCT: ${LOSS_PCT:-}
      PAYLOAD_KG: ${PAYLOAD_KG:-}
      LOG_LEVEL: ${LOG_LEVEL:-warning}
      EMULATOR_ARGS: ${EMULATOR_ARGS:-}
      INERVE_LAB_TOKEN: ${LAB_TOKEN:-inerve-compose}

  wxai:
    <<: *emulator
    profiles: [arms, test]
    environment:
      PLANT: wxai
      CLOCK: realtime
      LATENCY_MS: ${WXAI_LATENCY_MS:-}
      JITTER_MS: ${WXAI_JITTER_MS:-}
      INERVE_LAB_TOKEN: ${LAB_TOKEN:-inerve-compose}

  client:
    image: inerve-hil/client:${IMAGE_TAG:-local}
    build:
      <<: *build
      target: client
    depends_on:
      emulator:
        condition: service_healthy
    environment:
      INERVE_LAB_TOKEN: ${LAB_TOKEN:-inerve-compose}
    # The lesson's sweep across the container boundary; the table goes to stdout.
    command: >-
      python -m client sweep --host ${ARM_HOST:-emulator} --lab-host ${ARM_HOST:-emulator}
      --clock ${CLOCK:-virtual} ${CLIENT_ARGS:-}

  test:
    image: inerve-hil/test:${IMAGE_TAG:-local}
    build:
      <<: *build
      target: test
    profiles: [test]
    depends_on:
      emulator:
        condition: service_healthy
      wxai:
        condition: service_healthy
    environment:
      INERVE_COMPOSE_NETWORK: "1"
      EMULATOR_HOST: emulator
      WXAI_HOST: wxai
      INERVE_LAB_TOKEN: ${LAB_TOKEN:-inerve-compose}
    working_dir: /app
    # The tests come from the checkout (read-only), the code under test from the image.
    volumes:
      - ../tests:/app/tests:ro
      - ../pyproject.toml:/app/pyproject.toml:ro
    command: python -m pytest -m compose -p no:cacheprovider tests/compose

  rerun:
    image: inerve-hil/client:${IMAGE_TAG:-local}
    build:
      <<: *build
      target: client
    profiles: [rerun]
    # gRPC proxy on 9876 (clients: --connect --url rerun+http://rerun:9876/proxy) and the web
    # viewer on 9090; on a Linux host, open http://<this container's address>:9090.
    command: rerun --serve-web --bind 0.0.0.0 --port 9876 --web-viewer-port 9090

networks:
  default:
    internal: true
