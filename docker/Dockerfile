# Images of the iNerve emulator and of the host-side client, built from the checkout.
#
#   docker compose -f docker/compose.yaml up --build          # or, by hand:
#   docker build -f docker/Dockerfile --target emulator -t inerve-hil/emulator:local .
#
# Targets:
#   emulator  python -m emulator (numpy, msgpack, mujoco, scipy; no rerun), one arm on the
#             container's own address: TCP 50001 + UDP 50000, lab on 50010. Configured from
#             the environment (PLANT, CLOCK, LATENCY_MS, JITTER_MS, LOSS_PCT, INERVE_LAB_TOKEN,
#             ...; see emulator-entrypoint.sh); extra arguments are passed to the emulator.
#   client    python -m client (numpy, msgpack, scipy, MuJoCo for the arm model of
#             client/arm/, rerun-sdk) — also the rerun viewer of the compose file.
#   test      the client plus the vendor driver trossen-arm 1.11.0 and pytest, for the compose
#             tests run from inside the network (the tests are mounted, not copied).
#
# The build context is the repository; .dockerignore lets in only the project's packages,
# pyproject.toml, README.md and the few files of docker/ the stages copy. The `wheels` stage
# builds every wheel the images install: from the package index (PyPI, or the mirror the
# PIP_INDEX_URL build argument names), or, when docker/build-wheelhouse.sh has filled
# docker/wheelhouse/ on the host, from that alone with no index (for builders that cannot
# reach one). BASE_IMAGE defaults to the official image; docker/build-base-image.sh builds a
# local equivalent with debootstrap for hosts without a registry. Works with the classic
# builder and BuildKit alike (no syntax directive, no RUN --mount).

ARG BASE_IMAGE=python:3.11-slim-bookworm

# --- wheels: the third-party wheels of every image ------------------------------------------
# Only the requirement lists reach this stage, so neither a code change nor an edit of
# pyproject.toml that leaves them alone (a dev tool, a linter setting) rebuilds it or the venvs.
FROM ${BASE_IMAGE} AS requirements
COPY pyproject.toml docker/requirements.py /src/
RUN python3 /src/requirements.py /src/pyproject.toml /requirements

FROM ${BASE_IMAGE} AS wheels
# A mirror instead of PyPI: --build-arg PIP_INDEX_URL=... (and PIP_TRUSTED_HOST for http).
ARG PIP_INDEX_URL
ARG PIP_TRUSTED_HOST
ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_ROOT_USER_ACTION=ignore \
    PYTHONDONTWRITEBYTECODE=1
RUN python3 -m venv /opt/build
COPY --from=requirements /requirements/ /requirements/
# A README only, unless build-wheelhouse.sh filled it: then its wheels and no index.
COPY docker/wheelhouse/ /wheelhouse/
RUN set -eu; \
    if ls /wheelhouse/*.whl >/dev/null 2>&1; then \
        echo "wheels: from docker/wheelhouse/ only, no index"; \
        export PIP_NO_INDEX=1 PIP_FIND_LINKS=/wheelhouse; \
    fi; \
    /opt/build/bin/pip wheel --wheel-dir /wheels -r /requirements/build.txt \
        -r /requirements/emulator.txt -r /requirements/client.txt -r /requirements/test.txt; \
    /opt/build/bin/pip install --no-index --find-links /wheels -r /requirements/build.txt

# --- project: the project's own wheel, from the source ---------------------------------------
FROM wheels AS project
COPY pyproject.toml README.md /src/
COPY protocol/ /src/protocol/
COPY hostio/ /src/hostio/
COPY emulator/ /src/emulator/
COPY client/ /src/client/
RUN /opt/build/bin/pip wheel --no-deps --no-build-isolation --wheel-dir /project /src

# --- runtime: the base image, a non-root user, one venv, the project -------------------------
FROM ${BASE_IMAGE} AS runtime
RUN useradd --uid 10001 --user-group --create-home --home-dir /home/inerve --shell /bin/sh inerve
ENV PATH=/opt/venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_NO_INDEX=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_ROOT_USER_ACTION=ignore
WORKDIR /home/inerve

# Each image's venv of third-party wheels is a stage of its own, copied whole into the image:
# the project's wheel is installed last, so a code change rebuilds one small layer.
FROM wheels AS emulator-deps
RUN python3 -m venv /opt/venv \
    && /opt/venv/bin/pip install --no-index --find-links /wheels -r /requirements/emulator.txt

FROM runtime AS emulator
COPY --from=emulator-deps /opt/venv /opt/venv
COPY --from=project /project/ /tmp/project/
RUN pip install --no-deps /tmp/project/*.whl && rm -rf /tmp/project \
    && pip check && inerve-emulator --help >/dev/null && inerve-lab --help >/dev/null
COPY docker/emulator-entrypoint.sh /usr/local/bin/inerve-emulator-entrypoint
RUN chmod 0755 /usr/local/bin/inerve-emulator-entrypoint
ENV PLANT=wxai \
    CLOCK=realtime \
    LAB_PORT=50010
USER inerve
# numba compiles the firmware's loops into the user's cache once, here, not at each start.
RUN python -c 'from emulator import config; from emulator.core.assemble import build_arm; \
cfg = config.load(["--arm-ip", "127.0.0.1"]); build_arm(cfg.arms[0], cfg, 0)'
EXPOSE 50001/tcp 50000/udp 50010/tcp
# Healthy once the daemon answers the lab's `status` (the token, if any, from
# INERVE_LAB_TOKEN, which the lab command reads by itself).
HEALTHCHECK --interval=2s --timeout=5s --start-period=20s --retries=5 \
    CMD inerve-lab --lab-port "$LAB_PORT" --timeout 3 status || exit 1
ENTRYPOINT ["/usr/local/bin/inerve-emulator-entrypoint"]
CMD []

FROM wheels AS client-deps
# The `client` extra: scipy for the control design, MuJoCo for the arm model (client/arm/),
# rerun-sdk for the traces (rerun's own flags) and for the viewer service.
RUN python3 -m venv /opt/venv \
    && /opt/venv/bin/pip install --no-index --find-links /wheels -r /requirements/client.txt

FROM runtime AS client
COPY --from=client-deps /opt/venv /opt/venv
COPY --from=project /project/ /tmp/project/
RUN pip install --no-deps /tmp/project/*.whl && rm -rf /tmp/project \
    && pip check && inerve-client --help >/dev/null && python -c 'import rerun, mujoco'
USER inerve
ENTRYPOINT []
CMD ["inerve-client", "--help"]

FROM client-deps AS test-deps
RUN /opt/venv/bin/pip install --no-index --find-links /wheels -r /requirements/test.txt

FROM runtime AS test
COPY --from=test-deps /opt/venv /opt/venv
COPY --from=project /project/ /tmp/project/
RUN pip install --no-deps /tmp/project/*.whl && rm -rf /tmp/project \
    && pip check && python -c 'import client.__main__, emulator.__main__, pytest'
USER inerve
WORKDIR /app
ENTRYPOINT []
CMD ["python", "-m", "pytest", "-m", "compose", "-p", "no:cacheprovider", "tests/compose"]
