#!/usr/bin/env bash
# Starts a PostgreSQL server on loopback for the services' tests and prints
# a URL for it (a role `crypt3d` that may create databases). Installs
# Debian's postgresql if it is missing. Idempotent.
#   export CRYPT3D_TEST_PG="$(scripts/start-postgres.sh)"
set -euo pipefail
sudo_=""; [ "$(id -u)" -eq 0 ] || sudo_="sudo"
if ! ls /usr/lib/postgresql/*/bin/pg_ctl >/dev/null 2>&1; then
  $sudo_ apt-get install -y --no-install-recommends postgresql >/dev/null 2>&1 || {
    $sudo_ apt-get update >/dev/null
    $sudo_ apt-get install -y --no-install-recommends postgresql >/dev/null
  }
fi
version="$(ls /usr/lib/postgresql | sort -n | tail -1)"
port="${PGPORT_FOR_TESTS:-5432}"
if command -v pg_lsclusters >/dev/null && pg_lsclusters -h | awk '{print $1" "$2}' | grep -q "^$version main$"; then
  $sudo_ pg_ctlcluster "$version" main start >/dev/null 2>&1 || true
else
  $sudo_ pg_createcluster "$version" main --port "$port" --start >/dev/null
fi
as_pg() { if [ "$(id -u)" -eq 0 ]; then su postgres -c "$1"; else sudo -u postgres sh -c "$1"; fi; }
for _ in $(seq 1 50); do
  as_pg "psql -q -c 'SELECT 1'" >/dev/null 2>&1 && break
  sleep 0.2
done
as_pg "psql -q -v ON_ERROR_STOP=1 -c \"DO \\\$\\\$ BEGIN IF NOT EXISTS (SELECT FROM pg_roles WHERE rolname = 'crypt3d') THEN CREATE ROLE crypt3d LOGIN CREATEDB PASSWORD 'crypt3d'; END IF; END \\\$\\\$;\"" >/dev/null
echo "postgres://crypt3d:crypt3d@127.0.0.1:$port/postgres"
