#!/usr/bin/env bash
# Starts an S3-compatible server on loopback for the object-store tests:
# moto's server (PyPI `moto[server]`, installed into a virtual environment
# of its own if missing), with one bucket, `crypt3d-test`. Prints the
# environment the tests and workers read, one `export` per line, for
# `eval "$(scripts/start-s3.sh)"`. Idempotent: a server already answering
# is kept. Usage: scripts/start-s3.sh [DIR] (virtual environment and log;
# default /tmp/crypt3d-s3). Port 14900.
set -euo pipefail
dir="${1:-/tmp/crypt3d-s3}"
port=14900
mkdir -p "$dir"
if [ ! -x "$dir/venv/bin/moto_server" ]; then
  python3 -m venv "$dir/venv" >/dev/null
  "$dir/venv/bin/pip" install -q --disable-pip-version-check 'moto[server]==5.*' >&2
fi
if ! (exec 3<>"/dev/tcp/127.0.0.1/$port") 2>/dev/null; then
  nohup "$dir/venv/bin/moto_server" -H 127.0.0.1 -p "$port" >"$dir/server.log" 2>&1 &
  echo $! >"$dir/server.pid"
fi
for _ in $(seq 1 100); do
  if (exec 3<>"/dev/tcp/127.0.0.1/$port") 2>/dev/null; then
    # Any credentials are taken; the bucket is made once (again: a no-op).
    curl -fsS -X PUT "http://127.0.0.1:$port/crypt3d-test" >/dev/null
    cat <<ENV
export AWS_ENDPOINT=http://127.0.0.1:$port
export AWS_ALLOW_HTTP=true
export AWS_ACCESS_KEY_ID=crypt3d
export AWS_SECRET_ACCESS_KEY=crypt3d-test-only
export AWS_REGION=us-east-1
export CRYPT3D_TEST_S3=s3://crypt3d-test
ENV
    exit 0
  fi
  sleep 0.2
done
echo "the S3 server did not come up (log in $dir/server.log)" >&2
exit 1
