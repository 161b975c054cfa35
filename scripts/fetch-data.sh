#!/usr/bin/env bash
# Fetches the real MRI volumes from Debian packages into data/
# (without installing anything system-wide):
#   data/mricron/ch2.nii.gz, ch2bet.nii.gz   181x217x181 u8 T1 head (MNI Colin27)
#   data/brainsmall.den + .json sidecar      128x128x84 u8 head MRI (62-byte header)
#   data/KmeansTest_T1UCharRaw.nii.gz        128x128x62 i16 T1 slab (if available)
# Usage: scripts/fetch-data.sh [DIR]   (default: data)
set -euo pipefail
out="${1:-data}"
mkdir -p "$out"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
cd "$work"
if ! apt-get download mricron-data libvolpack1-dev >/dev/null 2>&1; then
  echo "apt-get download failed; running apt-get update first" >&2
  apt-get update >/dev/null
  apt-get download mricron-data libvolpack1-dev >/dev/null
fi
apt-get download insighttoolkit5-examples >/dev/null 2>&1 || echo "note: insighttoolkit5-examples not available; skipping the ITK slab" >&2
for deb in ./*.deb; do dpkg -x "$deb" extracted; done
cd - >/dev/null
mkdir -p "$out/mricron"
cp "$work"/extracted/usr/share/mricron/templates/ch2.nii.gz "$work"/extracted/usr/share/mricron/templates/ch2bet.nii.gz "$out/mricron/"
den=$(find "$work/extracted" -name 'brainsmall.den*' | head -n 1)
case "$den" in
  *.gz) gunzip -c "$den" > "$out/brainsmall.den" ;;
  *) cp "$den" "$out/brainsmall.den" ;;
esac
cat > "$out/brainsmall.den.json" <<'JSON'
{"dims": [128, 128, 84], "type": "u8", "endian": "little", "spacing": [1, 1, 1], "offset": 62, "orientation": "PIR"}
JSON
itk=$(find "$work/extracted" -name 'KmeansTest_T1UCharRaw.nii.gz' | head -n 1 || true)
[ -n "$itk" ] && cp "$itk" "$out/"
ls -l "$out" "$out/mricron"
