#!/usr/bin/env bash
# Fill docker/wheelhouse/ with every third-party wheel the images install, for the images'
# platform (Linux x86_64, CPython 3.11, glibc 2.36 — Debian bookworm), whatever this host is.
# Only for builders that cannot reach a package index (or not through TLS they trust): with
# wheels in docker/wheelhouse/, the images' `wheels` stage uses them alone and no index; without,
# it downloads from the index itself, and this script is not needed.
#
#   docker/build-wheelhouse.sh            # uses .venv/bin/python if present, else python3
#   PYTHON=/usr/bin/python3 docker/build-wheelhouse.sh
#
# The list comes from pyproject.toml through docker/requirements.py, as in the image; the
# project's own wheel is built in the image, from the source. Needs a package index here (PyPI,
# or whatever pip is configured with); later runs download only what is missing. Touches
# docker/wheelhouse/.built when done: the compose tests refresh a wheelhouse older than
# pyproject.toml.
set -euo pipefail

here="$(cd "$(dirname "$0")" && pwd)"
root="$(dirname "$here")"
out="${WHEELHOUSE:-$here/wheelhouse}"
if [[ -z "${PYTHON:-}" ]]; then
    if [[ -x "$root/.venv/bin/python" ]]; then PYTHON="$root/.venv/bin/python"; else PYTHON=python3; fi
fi
export PIP_DISABLE_PIP_VERSION_CHECK=1
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
say() { echo "build-wheelhouse: $*" >&2; }

mkdir -p "$out"
"$PYTHON" "$here/requirements.py" "$root/pyproject.toml" "$work"

# Every manylinux tag a bookworm system (glibc 2.36) accepts, newest first: given --platform,
# pip expands only the legacy manylinux2014/2010 names by itself.
platforms=()
for minor in $(seq 36 -1 17); do platforms+=(--platform "manylinux_2_${minor}_x86_64"); done
platforms+=(--platform manylinux2014_x86_64 --platform manylinux2010_x86_64
    --platform manylinux1_x86_64 --platform linux_x86_64)

say "wheels for cp311 manylinux x86_64 (from pyproject.toml)"
if ! "$PYTHON" -m pip download --dest "$out" \
    --only-binary=:all: "${platforms[@]}" \
    --implementation cp --python-version 3.11 --abi cp311 --abi abi3 --abi none \
    -r "$work/build.txt" -r "$work/emulator.txt" -r "$work/client.txt" -r "$work/test.txt" \
    >"$work/log" 2>&1; then
    cat "$work/log" >&2
    say "pip download failed"
    exit 1
fi
touch "$out/.built"
say "$(ls "$out"/*.whl | wc -l) wheels, $(du -sh "$out" | cut -f1) in $out"
