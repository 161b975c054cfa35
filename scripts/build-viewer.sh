#!/usr/bin/env bash
# Builds the browser viewer's WebAssembly into viewer/web/pkg/ (what
# `serve private --viewer-listen` and `demo --services --viewer` serve).
# Needs the wasm32-unknown-unknown target and wasm-bindgen-cli of the
# version Cargo.lock pins (.ci/run installs both).
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build -p crypt3d-viewer --target wasm32-unknown-unknown --release --locked
want=$(awk '/^name = "wasm-bindgen"$/ { getline; gsub(/"/, "", $3); print $3 }' Cargo.lock)
have=$(wasm-bindgen --version 2>/dev/null | awk '{print $2}')
if [ "$have" != "$want" ]; then
  echo "wasm-bindgen-cli $want is needed (found: ${have:-none}): cargo install wasm-bindgen-cli --version $want" >&2
  exit 1
fi
wasm-bindgen --target web --no-typescript --out-dir viewer/web/pkg \
  target/wasm32-unknown-unknown/release/crypt3d_viewer.wasm
ls -l viewer/web/pkg
