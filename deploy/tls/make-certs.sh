#!/bin/sh
# Make a private CA, a router certificate and one client certificate per participant, for the
# TLS endpoints of docs/deploy.md ("TLS"). Usage: deploy/tls/make-certs.sh OUT_DIR [ROLE...]
#   OUT_DIR/ca.pem            the CA every participant trusts (transport/link/tls/root_ca_certificate)
#   OUT_DIR/router.pem|.key   the router's certificate: CN=router, SAN router, localhost, 127.0.0.1
#   OUT_DIR/<role>.pem|.key   client certificates (CN=<role>) for mutual TLS (enable_mtls)
# Default roles: ugv1 ugv2 uav1 operator. Needs only the openssl CLI. Keys are never committed.
set -eu
out=${1:?usage: make-certs.sh OUT_DIR [ROLE...]}
shift
[ "$#" -gt 0 ] || set -- ugv1 ugv2 uav1 operator
mkdir -p "$out"
cd "$out"
days=${CERT_DAYS:-825}
openssl req -x509 -newkey rsa:2048 -nodes -sha256 -days "$days" -subj "/CN=hiermap-ca" \
  -keyout ca.key -out ca.pem 2>/dev/null
sign() {  # sign NAME SAN
  openssl req -newkey rsa:2048 -nodes -sha256 -subj "/CN=$1" -keyout "$1.key" -out "$1.csr" 2>/dev/null
  printf 'subjectAltName=%s\nbasicConstraints=CA:FALSE\nkeyUsage=digitalSignature,keyEncipherment\nextendedKeyUsage=serverAuth,clientAuth\n' "$2" > "$1.ext"
  openssl x509 -req -in "$1.csr" -CA ca.pem -CAkey ca.key -CAcreateserial -days "$days" -sha256 \
    -extfile "$1.ext" -out "$1.pem" 2>/dev/null
  rm -f "$1.csr" "$1.ext"
}
sign router "DNS:router,DNS:localhost,IP:127.0.0.1"
for role in "$@"; do sign "$role" "DNS:$role"; done
chmod 600 ./*.key
echo "certificates in $out: ca.pem router.pem $(for r in "$@"; do printf '%s.pem ' "$r"; done)"
