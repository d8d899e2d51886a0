#!/bin/sh
# Entrypoint of the emulator image: one emulated arm on this container's own address.
#
# The vendor driver cannot choose ports (TCP 50001, UDP 50000 on the controller's address), so
# every arm is a container of its own; `--arm-ip` must be an IPv4 address, so the container's
# address is looked up here (ARM_IP overrides it). The lab control plane listens on every
# address of the container when INERVE_LAB_TOKEN is set (the emulator refuses a non-loopback
# lab without a token), else on loopback only.
#
# Environment (empty or unset: the emulator's own default):
#   PLANT       wxai | double-integrator          CLOCK      realtime | virtual
#   LATENCY_MS  delay, both directions (ms)       JITTER_MS  jitter, both directions (ms)
#   LOSS_PCT    random loss, both directions (%)  LAB_PORT   lab port (default 50010)
#   PAYLOAD_KG  mass at the tool (kg)             LOG_LEVEL  debug | info | warning | error
#   LOG_FORMAT  text | json (default json: the container's stderr is not a terminal)
#   ARM_IP      address to serve (default: this container's)
#   UDP_ENDPOINT  handshake | source (source: behind NAT, e.g. Docker's published ports)
#   EMULATOR_ARGS  more flags for the emulator, split at spaces (e.g. "--seed 3 --watchdog idle")
#   INERVE_LAB_TOKEN  token every lab request must carry
# Arguments are passed on to `python -m emulator` after these (later flags win).
set -eu

if [ -z "${ARM_IP:-}" ]; then
    ARM_IP=$(python -c 'import socket; print(socket.gethostbyname(socket.gethostname()))')
fi
# shellcheck disable=SC2086 # EMULATOR_ARGS is a list of words
set -- --arm-ip "$ARM_IP" --lab-port "${LAB_PORT:-50010}" ${EMULATOR_ARGS:-} "$@"
if [ -n "${INERVE_LAB_TOKEN:-}" ]; then
    set -- --lab-host 0.0.0.0 --lab-token "$INERVE_LAB_TOKEN" "$@"
else
    set -- --lab-host 127.0.0.1 "$@"
    echo "emulator-entrypoint: INERVE_LAB_TOKEN is not set: the lab listens on loopback only" >&2
fi
[ -n "${LOG_LEVEL:-}" ] && set -- --log-level "$LOG_LEVEL" "$@"
[ -n "${LOG_FORMAT:-}" ] && set -- --log-format "$LOG_FORMAT" "$@"
[ -n "${PAYLOAD_KG:-}" ] && set -- --payload-kg "$PAYLOAD_KG" "$@"
[ -n "${LOSS_PCT:-}" ] && set -- --loss-pct "$LOSS_PCT" "$@"
[ -n "${JITTER_MS:-}" ] && set -- --jitter-ms "$JITTER_MS" "$@"
[ -n "${LATENCY_MS:-}" ] && set -- --latency-ms "$LATENCY_MS" "$@"
[ -n "${UDP_ENDPOINT:-}" ] && set -- --udp-endpoint "$UDP_ENDPOINT" "$@"
[ -n "${CLOCK:-}" ] && set -- --clock "$CLOCK" "$@"
[ -n "${PLANT:-}" ] && set -- --plant "$PLANT" "$@"

echo "emulator-entrypoint: python -m emulator $*" | sed 's/--lab-token [^ ]*/--lab-token ***/' >&2
exec python -m emulator "$@"
