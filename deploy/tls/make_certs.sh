#!/usr/bin/env bash
# Make a private certificate authority and certificates for mutual TLS between tde peers.
#
#   deploy/tls/make_certs.sh [-d DAYS] OUT_DIR NAME[=SAN,SAN...] ...
#
# OUT_DIR/ca.crt + ca.key: the CA (made once, reused by later runs, so Sensors can be
# added without re-issuing everything). For each NAME: OUT_DIR/NAME.crt + NAME.key,
# signed by the CA, CN=NAME (the name the access_control rules match), a SAN
# DNS:NAME plus the SANs given (DNS:..., IP:...). A peer that *dials* another checks
# the dialled host name or IP against the SANs of the certificate it is shown, so the
# Actor's certificate needs a SAN for every name or address the Sensors dial.
#
#   deploy/tls/make_certs.sh deploy/tls/out actor=IP:10.0.0.1 sensor-1 sensor-2 sensor-3
#
# Keys: ECDSA P-256 in PKCS#8 PEM, mode 0600. Certificates: X.509 v3, both
# serverAuth and clientAuth (a peer may listen and dial). Needs only the openssl CLI.
set -euo pipefail

days=825
if [[ "${1:-}" == "-d" ]]; then
    days="${2:?-d needs a number of days}"
    shift 2
fi
if [[ $# -lt 2 ]]; then
    sed -n '2,16p' "$0" | sed 's/^# \{0,1\}//' >&2
    exit 2
fi
out="$1"
shift
command -v openssl >/dev/null || { echo "make_certs.sh: openssl not found" >&2; exit 1; }
for spec in "$@"; do
    name="${spec%%=*}"
    if [[ ! "$name" =~ ^[A-Za-z0-9][A-Za-z0-9._-]{0,62}$ ]]; then
        echo "make_certs.sh: bad certificate name '$name' (letters, digits, . _ -)" >&2
        exit 2
    fi
done
mkdir -p "$out"
umask 077

newkey() { openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$1" 2>/dev/null; }

if [[ ! -f "$out/ca.crt" || ! -f "$out/ca.key" ]]; then
    newkey "$out/ca.key"
    openssl req -x509 -new -key "$out/ca.key" -sha256 -days "$days" -subj "/CN=tde-ca" \
        -addext "basicConstraints=critical,CA:TRUE,pathlen:0" \
        -addext "keyUsage=critical,keyCertSign,cRLSign" \
        -out "$out/ca.crt"
    echo "made CA $out/ca.crt"
fi

for spec in "$@"; do
    name="${spec%%=*}"
    extra=""
    [[ "$spec" == *=* ]] && extra=",${spec#*=}"
    ext="$(mktemp)"
    trap 'rm -f "$ext"' EXIT
    cat >"$ext" <<CONF
basicConstraints=critical,CA:FALSE
keyUsage=critical,digitalSignature
extendedKeyUsage=serverAuth,clientAuth
subjectAltName=DNS:${name}${extra}
CONF
    newkey "$out/$name.key"
    openssl req -new -key "$out/$name.key" -subj "/CN=$name" -out "$out/$name.csr"
    if ! err="$(openssl x509 -req -in "$out/$name.csr" -CA "$out/ca.crt" -CAkey "$out/ca.key" \
            -CAcreateserial -days "$days" -sha256 -extfile "$ext" -out "$out/$name.crt" 2>&1)"; then
        rm -f "$out/$name.csr" "$out/$name.key" "$out/$name.crt"
        echo "make_certs.sh: cannot sign '$spec' (check its SANs, e.g. IP:10.0.0.1 or DNS:host):" >&2
        echo "$err" | grep -v '^\s*$' | head -5 >&2
        exit 2
    fi
    rm -f "$out/$name.csr" "$ext"
    echo "made $out/$name.crt (CN=$name, SAN DNS:${name}${extra})"
done
chmod 0644 "$out/ca.crt" "$out"/*.crt
