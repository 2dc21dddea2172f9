#!/bin/sh
# A private CA and one certificate per role for Zenoh mutual TLS (deploy/zenoh/router-tls-acl.json5).
# The access-control rules match the certificates' common names: router, planner, operator, and one per
# driver (base, arms, audio) and for the simulated world (world), so that each may answer only its own keys.
#   sh deploy/zenoh/make-certs.sh /etc/roomhear/tls      (default: ./tls)
# Keep ca-key.pem offline; copy to each machine only ca.pem and that machine's role key and certificate.
set -eu
out="${1:-tls}"
days="${DAYS:-825}"
mkdir -p "$out"
cd "$out"
openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -days "$days" \
    -subj "/CN=roomhear-ca" -keyout ca-key.pem -out ca.pem 2>/dev/null
for role in router planner operator base arms audio world; do
    openssl req -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes \
        -subj "/CN=$role" -keyout "$role-key.pem" -out "$role.csr" 2>/dev/null
    printf 'subjectAltName=DNS:localhost,IP:127.0.0.1\nextendedKeyUsage=serverAuth,clientAuth\n' > "$role.ext"
    openssl x509 -req -in "$role.csr" -CA ca.pem -CAkey ca-key.pem -CAcreateserial -days "$days" \
        -extfile "$role.ext" -out "$role.pem" 2>/dev/null
    rm -f "$role.csr" "$role.ext"
done
chmod 600 ./*-key.pem
echo "wrote $(pwd): ca.pem and router, planner, operator, base, arms, audio, world (.pem + -key.pem)"
