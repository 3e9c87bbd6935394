#!/bin/sh
# Make a throwaway certificate set for zenoh TLS between the pdmp services (openssl CLI).
#   docker/tls/make-certs.sh OUTDIR [SERVICE ...]
# OUTDIR/ca.pem, ca.key          the deployment CA (keep ca.key offline in production)
# OUTDIR/router/                 ca.pem + router.pem/router.key (SAN: router, localhost, 127.0.0.1)
# OUTDIR/<service>/              ca.pem + client.pem/client.key (CN = <service>: the subject zenoh
#                                access control can match with cert_common_names)
# Default services: sensor map-trainer sampler planner-1 planner-2 client. EC P-256 keys, 30 days.
set -eu
out=${1:?usage: make-certs.sh OUTDIR [SERVICE ...]}
shift
[ $# -gt 0 ] || set -- sensor map-trainer sampler planner-1 planner-2 client
days=${PDMP_CERT_DAYS:-30}
mkdir -p "$out/router"
ec="-newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes"
openssl req -x509 $ec -keyout "$out/ca.key" -out "$out/ca.pem" -days "$days" -subj "/CN=pdmp-ca" \
  -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" 2>/dev/null
sign() {  # sign DIR NAME CN EXTENSIONS
  openssl req $ec -keyout "$1/$2.key" -out "$1/$2.csr" -subj "/CN=$3" 2>/dev/null
  printf '%s\n' "$4" > "$1/$2.ext"
  openssl x509 -req -in "$1/$2.csr" -CA "$out/ca.pem" -CAkey "$out/ca.key" -CAcreateserial \
    -out "$1/$2.pem" -days "$days" -extfile "$1/$2.ext" 2>/dev/null
  rm -f "$1/$2.csr" "$1/$2.ext"
  chmod 600 "$1/$2.key"
  cp "$out/ca.pem" "$1/ca.pem"
}
sign "$out/router" router router "basicConstraints=CA:FALSE
keyUsage=critical,digitalSignature,keyEncipherment
extendedKeyUsage=serverAuth,clientAuth
subjectAltName=DNS:router,DNS:localhost,IP:127.0.0.1"
for s in "$@"; do
  mkdir -p "$out/$s"
  sign "$out/$s" client "$s" "basicConstraints=CA:FALSE
keyUsage=critical,digitalSignature,keyEncipherment
extendedKeyUsage=clientAuth"
done
# the containers run as uid 1000 (docker/Dockerfile.*) and read the keys through a bind mount
uid=${PDMP_CERT_UID:-1000}
if [ "$(id -u)" = 0 ]; then
  chown -R "$uid:$uid" "$out"
elif [ "$(id -u)" != "$uid" ]; then
  echo "warning: the keys belong to uid $(id -u), the containers run as uid $uid and cannot read them:" >&2
  echo "  sudo chown -R $uid:$uid $out" >&2
fi
echo "certificates in $out"
