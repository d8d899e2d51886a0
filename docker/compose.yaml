# The emulator and the client as separate containers on a private network.
#
#   docker compose -f docker/compose.yaml up --build                 # registry: official base
#   BASE_IMAGE=$(docker/build-base-image.sh) \
#       docker compose -f docker/compose.yaml up --build             # no registry: local base
#
# `up` starts `emulator` (the lesson's double integrator, virtual clock) and `client` (the
# lesson's sweep against it by service name), which prints the table and exits; stop the
# emulator with Ctrl-C, or add `--exit-code-from client`. These sit on one network marked
# `internal: true`: no container of it can reach anything outside it, and nothing is published.
# Works with `docker compose` (v2) and `docker-compose` (1.29). See docker/README.md.
#
# Profiles: `arms` adds `wxai`, a second arm (MuJoCo WidowX AI, realtime clock) of its own name;
# `test` adds `wxai` and `test` (the in-network compose tests); `rerun` adds the viewer;
# `published` adds `arm` and `viewer`, an arm and a viewer whose ports are published on the
# host (on PUBLISH_IP, default 127.0.0.1), for a driver or a browser outside Docker (Docker
# Desktop on macOS or Windows). Several identical arms: `--scale emulator=N` (each replica
# its own address, same service name); several different ones: copy `wxai` under another name.

x-images: &build
  # The repository is the context (.dockerignore keeps it to the source); the Dockerfile
  # builds the wheels itself, or takes them from docker/wheelhouse/ when it holds any.
  context: ..
  dockerfile: docker/Dockerfile
  args:
    BASE_IMAGE: ${BASE_IMAGE:-python:3.11-slim-bookworm}

# The image's HEALTHCHECK (`inerve-lab status`) tells `depends_on` when an arm serves.
x-emulator: &emulator
  image: inerve-hil/emulator:${IMAGE_TAG:-local}
  build:
    <<: *build
    target: emulator
  init: true
  stop_grace_period: 5s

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
      LOG_FORMAT: ${LOG_FORMAT:-}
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
    # The tests and their harness come from the checkout (read-only), the code under test
    # from the image.
    volumes:
      - ../tests:/app/tests:ro
      - ../harness:/app/harness:ro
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

  # --- published: ports on the host ---------------------------------------------------------
  # Published ports need a network with a gateway, `published` (the others stay internal).
  # The arm sits on it alone (it serves the one address it finds); the viewer on both, so the
  # `client` container can stream to it too. Bound to PUBLISH_IP (default 127.0.0.1).
  arm:
    <<: *emulator
    profiles: [published]
    networks: [published]
    environment:
      PLANT: ${ARM_PLANT:-wxai}
      CLOCK: realtime
      # Docker's port publishing rewrites the datagrams' source (the gateway's address and
      # a port of its own): the arm answers where they come from, not where the handshake says.
      UDP_ENDPOINT: source
      LATENCY_MS: ${LATENCY_MS:-}
      JITTER_MS: ${JITTER_MS:-}
      LOSS_PCT: ${LOSS_PCT:-}
      PAYLOAD_KG: ${PAYLOAD_KG:-}
      LOG_LEVEL: ${LOG_LEVEL:-warning}
      LOG_FORMAT: ${LOG_FORMAT:-}
      EMULATOR_ARGS: ${EMULATOR_ARGS:-}
      INERVE_LAB_TOKEN: ${LAB_TOKEN:-inerve-compose}
    ports:
      - ${PUBLISH_IP:-127.0.0.1}:50001:50001/tcp  # configuration
      - ${PUBLISH_IP:-127.0.0.1}:50000:50000/udp  # real time
      - ${PUBLISH_IP:-127.0.0.1}:50010:50010/tcp  # lab (token: LAB_TOKEN)

  viewer:
    image: inerve-hil/client:${IMAGE_TAG:-local}
    build:
      <<: *build
      target: client
    profiles: [published]
    networks: [default, published]
    # Clients: --connect --url rerun+http://viewer:9876/proxy in the network,
    # rerun+http://127.0.0.1:9876/proxy on the host; browser:
    # http://127.0.0.1:9090/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A9876%2Fproxy
    command: rerun --serve-web --bind 0.0.0.0 --port 9876 --web-viewer-port 9090
    ports:
      - ${PUBLISH_IP:-127.0.0.1}:9876:9876/tcp  # gRPC proxy
      - ${PUBLISH_IP:-127.0.0.1}:9090:9090/tcp  # web viewer

networks:
  default:
    internal: true
  published: {}
