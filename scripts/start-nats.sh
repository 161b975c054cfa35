#!/usr/bin/env bash
# Starts a three-node NATS JetStream cluster on loopback (Debian's
# nats-server, installed if missing), for the scale-out tests; prints the
# client URLs, comma-separated. Idempotent: nodes already answering are
# kept. Usage: scripts/start-nats.sh [DIR] (state and logs; default
# /tmp/crypt3d-nats). Client ports 14222-14224, cluster ports 16222-16224.
set -euo pipefail
dir="${1:-/tmp/crypt3d-nats}"
if ! command -v nats-server >/dev/null 2>&1; then
  sudo_=""; [ "$(id -u)" -eq 0 ] || sudo_="sudo"
  $sudo_ apt-get install -y --no-install-recommends nats-server >/dev/null 2>&1 || {
    $sudo_ apt-get update >/dev/null
    $sudo_ apt-get install -y --no-install-recommends nats-server >/dev/null
  }
fi
mkdir -p "$dir"
routes="nats://127.0.0.1:16222,nats://127.0.0.1:16223,nats://127.0.0.1:16224"
urls=()
for i in 0 1 2; do
  port=$((14222 + i)) cport=$((16222 + i)) name="n$i"
  urls+=("nats://127.0.0.1:$port")
  if (exec 3<>"/dev/tcp/127.0.0.1/$port") 2>/dev/null; then
    continue
  fi
  mkdir -p "$dir/$name"
  nohup nats-server -a 127.0.0.1 -p "$port" -n "$name" -js -sd "$dir/$name" \
    --cluster_name crypt3d --cluster "nats://127.0.0.1:$cport" --routes "$routes" \
    -l "$dir/$name.log" >/dev/null 2>&1 &
  echo $! >"$dir/$name.pid"
done
# Ready when every node answers and JetStream has a meta leader.
for _ in $(seq 1 100); do
  ready=1
  for i in 0 1 2; do
    (exec 3<>"/dev/tcp/127.0.0.1/$((14222 + i))") 2>/dev/null || ready=0
  done
  if [ "$ready" -eq 1 ] && grep -qs "JetStream cluster new metadata leader\|Self is new JetStream cluster metadata leader" "$dir"/n*.log; then
    (IFS=,; echo "${urls[*]}")
    exit 0
  fi
  sleep 0.2
done
echo "the NATS cluster did not come up (logs in $dir)" >&2
exit 1
