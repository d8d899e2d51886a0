# Images of the iNerve emulator and of the host-side client, built from a wheelhouse only.
#
#   docker/build-wheelhouse.sh                      # fills docker/wheelhouse/ (once, needs PyPI)
#   docker build -f docker/Dockerfile --target emulator -t inerve-hil/emulator:local docker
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
# The build context is docker/ (not the repository: no .venv sent to the daemon); the project
# itself arrives as its wheel in the wheelhouse. Nothing is fetched from any index (--no-index),
# so the only registry access is the base image: BASE_IMAGE defaults to the official image, and
# docker/build-base-image.sh builds a local equivalent with debootstrap for registry-less hosts.
# Works with the classic builder and BuildKit alike (no syntax directive, no RUN --mount).

ARG BASE_IMAGE=python:3.11-slim-bookworm

# --- virtual environments of the third-party wheels ------------------------------------------
# The project's own wheel is installed last, in each final stage: a code change rebuilds one
# small layer, not the venvs.
FROM ${BASE_IMAGE} AS wheels
ENV PIP_NO_INDEX=1 \
    PIP_FIND_LINKS=/wheelhouse \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_ROOT_USER_ACTION=ignore \
    PYTHONDONTWRITEBYTECODE=1
RUN python3 -m venv /opt/venv
COPY wheelhouse/*.whl /wheelhouse/
COPY wheelhouse/requirements/ /wheelhouse/requirements/

FROM wheels AS emulator-deps
RUN /opt/venv/bin/pip install -r /wheelhouse/requirements/emulator.txt

FROM wheels AS client-deps
# The `client` extra: scipy for the control design, MuJoCo for the arm model (client/arm/),
# rerun-sdk for --rerun and for the viewer service.
RUN /opt/venv/bin/pip install -r /wheelhouse/requirements/client.txt

FROM client-deps AS test-deps
RUN /opt/venv/bin/pip install -r /wheelhouse/requirements/test.txt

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

FROM runtime AS emulator
COPY --from=emulator-deps /opt/venv /opt/venv
COPY wheelhouse/project/ /tmp/project/
RUN pip install --no-deps /tmp/project/*.whl && rm -rf /tmp/project \
    && pip check && python -c 'import emulator.server, mujoco, scipy'
COPY emulator-entrypoint.sh /usr/local/bin/inerve-emulator-entrypoint
COPY healthcheck.py /usr/local/bin/inerve-healthcheck
RUN chmod 0755 /usr/local/bin/inerve-emulator-entrypoint /usr/local/bin/inerve-healthcheck
ENV PLANT=wxai \
    CLOCK=realtime \
    LAB_PORT=50010
USER inerve
EXPOSE 50001/tcp 50000/udp 50010/tcp
# The lab channel answers {"op": "status"} with ok: true once the daemon serves.
HEALTHCHECK --interval=2s --timeout=3s --start-period=20s --retries=5 \
    CMD ["python", "/usr/local/bin/inerve-healthcheck"]
ENTRYPOINT ["/usr/local/bin/inerve-emulator-entrypoint"]
CMD []

FROM runtime AS client
COPY --from=client-deps /opt/venv /opt/venv
COPY wheelhouse/project/ /tmp/project/
RUN pip install --no-deps /tmp/project/*.whl && rm -rf /tmp/project \
    && pip check && python -c 'import client.__main__, scipy, mujoco, rerun'
USER inerve
ENTRYPOINT []
CMD ["python", "-m", "client", "--help"]

FROM runtime AS test
COPY --from=test-deps /opt/venv /opt/venv
COPY wheelhouse/project/ /tmp/project/
RUN pip install --no-deps /tmp/project/*.whl && rm -rf /tmp/project \
    && pip check && python -c 'import client.__main__, emulator.server, trossen_arm, pytest'
USER inerve
WORKDIR /app
ENTRYPOINT []
CMD ["python", "-m", "pytest", "-m", "compose", "-p", "no:cacheprovider", "tests/compose"]
