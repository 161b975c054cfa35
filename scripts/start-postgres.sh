#!/usr/bin/env bash
# Starts a PostgreSQL server on loopback for the services' tests and prints
# a URL for it (a role `crypt3d` that may create databases). Installs
# Debian's postgresql (and openssl) if missing. Idempotent. The server
# speaks TLS with a certificate for 127.0.0.1 from a CA made here; the URL
# names that CA (sslrootcert=), so connections are TLS, verified. With
# PG_PLAIN=1 the URL is the plain one.
#   export CRYPT3D_TEST_PG="$(scripts/start-postgres.sh)"
set -euo pipefail
sudo_=""; [ "$(id -u)" -eq 0 ] || sudo_="sudo"
if ! command -v openssl >/dev/null; then
  $sudo_ apt-get install -y --no-install-recommends openssl >/dev/null 2>&1 || {
    $sudo_ apt-get update >/dev/null
    $sudo_ apt-get install -y --no-install-recommends openssl >/dev/null
  }
fi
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
# TLS: a CA and a server certificate for 127.0.0.1, made once.
tls=/var/lib/postgresql/crypt3d-tls
if ! $sudo_ test -f "$tls/server.key"; then
  work="$(mktemp -d)"
  openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -days 3650 \
    -subj "/CN=crypt3d test PostgreSQL CA" -keyout "$work/ca.key" -out "$work/ca.pem" \
    -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" 2>/dev/null
  openssl req -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -subj "/CN=127.0.0.1" \
    -keyout "$work/server.key" -out "$work/server.csr" 2>/dev/null
  printf 'subjectAltName=IP:127.0.0.1,DNS:localhost\nbasicConstraints=CA:FALSE\nextendedKeyUsage=serverAuth\n' > "$work/ext"
  openssl x509 -req -in "$work/server.csr" -CA "$work/ca.pem" -CAkey "$work/ca.key" -CAcreateserial \
    -days 3650 -extfile "$work/ext" -out "$work/server.pem" 2>/dev/null
  $sudo_ mkdir -p "$tls"
  $sudo_ cp "$work/ca.pem" "$work/server.pem" "$work/server.key" "$tls/"
  $sudo_ chown -R postgres:postgres "$tls"
  $sudo_ chmod 755 "$tls"; $sudo_ chmod 644 "$tls/ca.pem" "$tls/server.pem"; $sudo_ chmod 600 "$tls/server.key"
  rm -rf "$work"
fi
as_pg "psql -q -v ON_ERROR_STOP=1 -c \"ALTER SYSTEM SET ssl = on\" -c \"ALTER SYSTEM SET ssl_cert_file = '$tls/server.pem'\" -c \"ALTER SYSTEM SET ssl_key_file = '$tls/server.key'\" -c \"SELECT pg_reload_conf()\"" >/dev/null
if [ "${PG_PLAIN:-0}" = 1 ]; then
  echo "postgres://crypt3d:crypt3d@127.0.0.1:$port/postgres"
else
  echo "postgres://crypt3d:crypt3d@127.0.0.1:$port/postgres?sslrootcert=$tls/ca.pem"
fi
