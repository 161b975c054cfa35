#!/usr/bin/env bash
# End-to-end measurement of every party's step on an N³ phantom rendered to
# an M² image (default 128³ → 128², 1024-bit n, shared-e1): wall time and
# peak memory (GNU time's maximum RSS) of each command.
# Usage: [LAYOUT=shared|per-voxel] [PREDEC=per-sample|per-pixel] \
#        [PROFILE=full|half|short] [INGEST=two-stage|direct] \
#        scripts/e2e-bench.sh [N] [M] [STEP] [WORKDIR]
# INGEST=direct: a trusted writer packs under the master public keys and
# the public cloud only validates (SECURITY.md, Direct ingest).
set -euo pipefail
n="${1:-128}"; m="${2:-128}"; step="${3:-1}"; w="${4:-$(mktemp -d)}"
layout="${LAYOUT:-shared}"; predec="${PREDEC:-per-sample}"
profile="${PROFILE:-full}"; ingest="${INGEST:-two-stage}"
b="${B:-./target/release/3dcrypt}"
[ -x "$b" ] || cargo build --release -p crypt3d-cli
rm -rf "$w"; mkdir -p "$w"
run() {
  local name="$1"; shift
  /usr/bin/time -f "%e %M" -o "$w/.time" "$b" --quiet "$@" >/dev/null
  read -r secs kib < "$w/.time"
  printf '%-34s %10s s %10.1f MiB\n' "$name" "$secs" "$(echo "$kib / 1024" | bc -l)"
}
e=$((n - 1))
echo "phantom ${n}^3 -> ${m}^2 image, step $step, 1024-bit n, $profile profile, $ingest ingest, $layout layout, colour pre-decrypted $predec, $(nproc) cores"
run "kma init" kma init --dir "$w/kma" --modulus-bits 1024 --profile "$profile"
run "kma add-user (alice)" kma add-user --dir "$w/kma" --user alice --user-dir "$w/alice" --public "$w/public" --private "$w/private"
if [ "$ingest" = direct ]; then
  run "kma add-writer (lab)" kma add-writer --dir "$w/kma" --writer lab --writer-dir "$w/lab" --public "$w/public" 2>/dev/null
  run "pack --direct (trusted writer)" pack --phantom "$n" --layout "$layout" --keys "$w/lab" --user lab --direct --out "$w/v.3dcv" 2>/dev/null
  run "store (public cloud: validate)" store --public "$w/public" --volume v --allow alice "$w/v.3dcv"
else
  run "pack (outsourcer)" pack --phantom "$n" --layout "$layout" --keys "$w/alice" --user alice --out "$w/v.3dcv" 2>/dev/null
  run "store (public cloud)" store --public "$w/public" --volume v "$w/v.3dcv"
fi
run "request (user)" request --keys "$w/alice" --user alice --width "$m" --height "$m" --step "$step" --extent "$e,$e,$e" --colour-predecryption "$predec" --out "$w/r" --pending "$w/p"
run "render (public cloud)" render --public "$w/public" --volume v --request "$w/r" --out "$w/pr"
if [ "$predec" = per-pixel ]; then
  run "finish (private cloud)" finish --private "$w/private" --in "$w/pr" --out "$w/img" --pixels-out "$w/px"
  run "predecrypt (public cloud)" predecrypt --public "$w/public" --in "$w/px" --out "$w/pre"
  run "decrypt (user)" decrypt --keys "$w/alice" --pending "$w/p" --in "$w/img" --pixels "$w/pre" --out "$w/out.png"
  ls -l "$w/v.3dcv" "$w/pr" "$w/img" "$w/px" "$w/pre" | awk '{print $5, $9}'
else
  run "finish (private cloud)" finish --private "$w/private" --in "$w/pr" --out "$w/img"
  run "decrypt (user)" decrypt --keys "$w/alice" --pending "$w/p" --in "$w/img" --out "$w/out.png"
  ls -l "$w/v.3dcv" "$w/pr" "$w/img" | awk '{print $5, $9}'
fi
