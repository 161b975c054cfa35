#!/usr/bin/env bash
# Renders the README gallery: each given MRI volume through the whole
# encrypted pipeline (`3dcrypt demo`, shared-e1 layout, 1024-bit n, the
# default anterior view, --crop) at each image size, keeping bob's
# decrypted image, the float reference and the timings.
# Usage: scripts/gallery.sh [SIZES...]   (default: 128 256)
#        ONLY="ch2 kmeans" scripts/gallery.sh 256   (some volumes only)
# Needs scripts/fetch-data.sh first, a release build, and about 13 GB free
# for the largest run (removed after each).
set -euo pipefail
sizes=("${@:-128 256}")
read -r -a sizes <<< "${sizes[*]}"
bin=target/release/3dcrypt
out=docs/gallery
work="${GALLERY_WORK:-$(mktemp -d)}"
mkdir -p "$work"
mkdir -p "$out"
for size in "${sizes[@]}"; do
  for spec in "brainsmall:data/brainsmall.den:mri-head" "kmeans:data/KmeansTest_T1UCharRaw.nii.gz:mri-head" \
              "ch2bet:data/mricron/ch2bet.nii.gz:mri-brain" "ch2:data/mricron/ch2.nii.gz:mri-head"; do
    IFS=: read -r name input tf <<< "$spec"
    if [ -n "${ONLY:-}" ] && [[ " $ONLY " != *" $name "* ]]; then continue; fi
    [ -e "$input" ] || { echo "skipping $name: $input absent (scripts/fetch-data.sh)"; continue; }
    d="$work/$name-$size"
    rm -rf "$d"
    start=$(date +%s.%N)
    "$bin" --quiet demo --out "$d" --input "$input" --tf "$tf" --crop --image "$size" > "$d.log" 2>&1 || { cat "$d.log"; exit 1; }
    end=$(date +%s.%N)
    cp "$d/user.png" "$out/$name-$size.png"
    cp "$d/reference.png" "$out/$name-$size-reference.png"
    python3 - "$d/summary.json" "$name" "$size" "$start" "$end" >> "$out/timings.jsonl" <<'PY'
import json, sys
s = json.load(open(sys.argv[1]))
t = s["timings_s"]
print(json.dumps({"volume": sys.argv[2], "image": int(sys.argv[3]),
                  "total_s": round(float(sys.argv[5]) - float(sys.argv[4]), 1),
                  "render_s": round(t.get("render (public cloud)", 0), 1),
                  "finish_s": round(t.get("finish (private cloud)", 0), 1),
                  "decrypt_s": round(t.get("decrypt (bob)", 0), 2),
                  "exact": s["exact"], "psnr_db": s["psnr_db"]}))
PY
    tail -n 1 "$out/timings.jsonl"
    rm -rf "$d"
  done
done
