#!/usr/bin/env bash
# `3dcrypt bench` against the single-threaded GMP peer (gmp_peer.py), on the
# same machine in the same run: RUNS interleaved runs of each, medians, and
# the ratio peer / ours per step (encrypt + ingest per voxel; public per
# sample with per-pixel work amortised over the samples of a pixel; private
# per sample; user per pixel).
# Usage: [RUNS=9] [BITS=1024] [CONFIGS="full half short full:direct"] \
#        [PYTHON=python3] [PEER_ARGS="--voxels 48 --pixels 32"] scripts/peer/compare.sh
# A config is a profile, optionally with `:direct` (trusted-outsourcer
# ingest: encryption under the master public keys, validation only).
# Needs gmpy2 for PYTHON (pip install gmpy2, or Debian's python3-gmpy2).
set -euo pipefail
runs="${RUNS:-9}"; bits="${BITS:-1024}"; configs="${CONFIGS:-full half short full:direct}"
py="${PYTHON:-python3}"; b="${B:-./target/release/3dcrypt}"
# Enough items per step that the peer's per-item medians are not timer noise.
peer_args="${PEER_ARGS:---voxels 48 --pixels 32}"
here="$(cd "$(dirname "$0")" && pwd)"
[ -x "$b" ] || cargo build --release -p crypt3d-cli
"$py" -c 'import gmpy2' 2>/dev/null || { echo "compare.sh: $py has no gmpy2 (pip install gmpy2)" >&2; exit 2; }
out="$(mktemp -d)"; trap 'rm -rf "$out"' EXIT
for _ in $(seq "$runs"); do
  # shellcheck disable=SC2086
  "$py" "$here/gmp_peer.py" --bits "$bits" $peer_args >> "$out/peer.jsonl"
  for c in $configs; do
    ingest=two-stage; [ "${c#*:}" = direct ] && ingest=direct
    "$b" --quiet bench --modulus-bits "$bits" --layout per-voxel --profile "${c%%:*}" \
      --ingest "$ingest" --json | tail -n 1 >> "$out/$c.jsonl"
  done
done
"$py" - "$out" "$runs" $configs <<'EOF'
import json, statistics as st, sys
out, runs, profiles = sys.argv[1], sys.argv[2], sys.argv[3:]
load = lambda n: [json.loads(l) for l in open(f"{out}/{n}.jsonl")]
peer = load("peer")
med = lambda rows, f: st.median(f(r) for r in rows)
steps = [
    ("encrypt + ingest, per voxel", lambda r: r["store_us_per_voxel"],
     lambda r: r["encrypt_us_per_voxel"] + r["ingest_us_per_voxel"]),
    ("public, per sample", lambda r: r["public_us_per_sample"],
     lambda r: r["public_us_per_sample"] + r["public_predecrypt_us_per_pixel"]
     * r["image_side"] ** 2 / max(r["samples"], 1)),
    ("private, per sample", lambda r: r["private_us_per_sample"], lambda r: r["private_us_per_sample"]),
    ("user, per pixel", lambda r: r["user_us_per_pixel"], lambda r: r["user_us_per_pixel"]),
]
ours = {p: load(p) for p in profiles}
print(f"{peer[0]['peer']} vs 3dcrypt bench ({ours[profiles[0]][0]['threads']} threads), "
      f"{peer[0]['modulus_bits']}-bit n, per-voxel layout, medians of {runs} interleaved runs (µs)")
print("%-30s %10s" % ("step", "peer") + "".join("%18s" % p for p in profiles))
for name, fp, fo in steps:
    pm = med(peer, fp)
    cells = "".join("%10.0f (%4.1fx)" % (med(ours[p], fo), pm / med(ours[p], fo)) for p in profiles)
    print("%-30s %10.0f" % (name, pm) + cells)
EOF
