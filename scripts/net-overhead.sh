#!/usr/bin/env bash
# The network path's overhead for one render of the demo volume: the file
# flow's request + render + finish (+ predecrypt) + decrypt steps against
# the same render through both servers (`demo --services`), RUNS
# interleaved runs each, medians. Usage: scripts/net-overhead.sh [DEMO ARGS]
set -euo pipefail
B="${B:-./target/release/3dcrypt}"
RUNS="${RUNS:-5}"
tmp="$(mktemp -d)"; trap 'rm -rf "$tmp"' EXIT
for i in $(seq 1 "$RUNS"); do
  "$B" --quiet demo --out "$tmp/f$i" "$@" >/dev/null 2>&1
  "$B" --quiet demo --services --out "$tmp/s$i" "$@" >/dev/null 2>&1
done
python3 - "$tmp" "$RUNS" <<'PY'
import json, statistics, sys
d, n = sys.argv[1], int(sys.argv[2])
files, nets = [], []
for i in range(1, n + 1):
    f = json.load(open(f"{d}/f{i}/summary.json"))["timings_s"]
    s = json.load(open(f"{d}/s{i}/summary.json"))["timings_s"]
    files.append(sum(v for k, v in f.items() if k.split(" ")[0] in ("request", "render", "finish", "predecrypt", "decrypt")))
    nets.append(s["render, finish, decrypt (https, bob)"])
    assert json.load(open(f"{d}/s{i}/summary.json"))["exact"]
mf, mn = statistics.median(files), statistics.median(nets)
print(json.dumps({"runs": n, "file_flow_s": mf, "https_s": mn, "overhead_s": mn - mf, "ratio": mn / mf}))
PY
