#!/usr/bin/env bash
# The Python package's tests: builds the wheel with maturin, installs it in
# a fresh virtual environment with the test dependencies from PyPI
# (pytest, nibabel, matplotlib), and runs python/tests against it and the
# workspace's 3dcrypt binary (built here if missing). Needs python3 with
# venv; installs everything else itself.
#
#   bash scripts/python-tests.sh [PYTEST ARGS...]
#
# PROFILE=release builds an optimised wheel (minutes longer; what users
# install); the default is the dev profile, which shares the workspace's
# debug build.
set -euo pipefail
cd "$(dirname "$0")/.."
profile="${PROFILE:-dev}"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
python3 -m venv "$work/build"
"$work/build/bin/pip" install --quiet --disable-pip-version-check "maturin>=1.9,<2"
"$work/build/bin/maturin" build --quiet --profile "$profile" \
  --manifest-path python/Cargo.toml --out "$work/wheels"
wheel="$(ls "$work"/wheels/crypt3d-*.whl)"
echo "built $(basename "$wheel") ($(du -h "$wheel" | cut -f1))"
# A fresh environment that has only the wheel and the test dependencies.
python3 -m venv "$work/test"
"$work/test/bin/pip" install --quiet --disable-pip-version-check "$wheel" pytest nibabel matplotlib
[ -n "${CRYPT3D_BIN:-}" ] || [ -x target/debug/3dcrypt ] || cargo build -p crypt3d-cli --locked
cd python
"$work/test/bin/python" -m pytest -q "$@" tests
