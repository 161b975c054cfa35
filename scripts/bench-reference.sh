#!/usr/bin/env bash
# BENCHMARKS.md's reference tables: `3dcrypt bench` for each layout, key
# size, profile and ingest path, RUNS interleaved runs of each (medians),
# printed as the Markdown tables the file shows, with the totals
# extrapolated to the paper's 256³ volume (16,777,216 voxels), 3.4 M
# samples and 256² pixels.
# Usage: [RUNS=3] [BITS="1024 2048"] [B=target/release/3dcrypt] scripts/bench-reference.sh
set -euo pipefail
runs="${RUNS:-3}"; bits_list="${BITS:-1024 2048}"; b="${B:-./target/release/3dcrypt}"
[ -x "$b" ] || cargo build --release -p crypt3d-cli
out="$(mktemp -d)"; trap 'rm -rf "$out"' EXIT
configs="shared:full:two-stage per-voxel:full:two-stage per-voxel:full:direct per-voxel:half:two-stage per-voxel:half:direct per-voxel:short:two-stage per-voxel:short:direct"
for _ in $(seq "$runs"); do
  for bits in $bits_list; do
    for c in $configs; do
      IFS=: read -r layout profile ingest <<<"$c"
      "$b" --quiet bench --modulus-bits "$bits" --layout "$layout" --profile "$profile" \
        --ingest "$ingest" --json | tail -n 1 >> "$out/$bits-$c.jsonl"
    done
  done
done
python3 - "$out" "$runs" "$bits_list" $configs <<'PY'
import json, statistics as st, sys, platform
out, runs, bits_list, configs = sys.argv[1], sys.argv[2], sys.argv[3].split(), sys.argv[4:]
VOXELS, SAMPLES, PIXELS = 256**3, 3.4e6, 256**2
def dur(us_total):
    s = us_total / 1e6
    return f"{s / 3600:.2f} h" if s >= 3600 else f"{s / 60:.1f} min" if s >= 60 else f"{s:.1f} s"
cpu = next((l.split(":", 1)[1].strip() for l in open("/proc/cpuinfo") if l.startswith("model name")), platform.machine())
flags = open("/proc/cpuinfo").read()
ifma = "AVX-512 IFMA" if "avx512ifma" in flags else "no AVX-512 IFMA"
print(f"Machine: {cpu}, {len([l for l in open('/proc/cpuinfo') if l.startswith('processor')])} vCPUs, {ifma}; medians of {runs} interleaved runs; µs per item on all threads.\n")
for bits in bits_list:
    print(f"**{bits}-bit n**\n")
    print("| layout | profile | ingest | encrypt / voxel | ingest / voxel | public / sample | pre-decrypt / pixel | private / sample | user / pixel | encrypt + store | public | private | user |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for c in configs:
        rows = [json.loads(l) for l in open(f"{out}/{bits}-{c}.jsonl")]
        m = lambda k: st.median(r[k] for r in rows)
        enc, ing, pub, pre, priv, user = (m(k) for k in ("encrypt_us_per_voxel", "ingest_us_per_voxel",
            "public_us_per_sample", "public_predecrypt_us_per_pixel", "private_us_per_sample", "user_us_per_pixel"))
        layout, profile, ingest = c.split(":")
        cells = [layout, profile, ingest] + [f"{v:,.1f}" if v < 100 else f"{v:,.0f}" for v in (enc, ing, pub)] \
            + ["–" if pre == 0 else f"{pre:,.0f}"] + [f"{v:,.1f}" if v < 100 else f"{v:,.0f}" for v in (priv, user)] \
            + [dur((enc + ing) * VOXELS), dur(pub * SAMPLES + pre * PIXELS), dur(priv * SAMPLES), dur(user * PIXELS)]
        print("| " + " | ".join(cells) + " |")
    print()
PY
