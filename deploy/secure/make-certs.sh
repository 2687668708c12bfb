#!/bin/sh
# make-certs.sh: the certificate authority and one certificate per ROLE for
# the secure Zenoh profile (docs/security.md).
#
#   deploy/secure/make-certs.sh OUT_DIR [ROLE ...]
#
# Makes, in OUT_DIR:
#   ca.pem, ca.key              the site's certificate authority (ca.key stays
#                               on the machine that makes certificates, never
#                               on a field host)
#   <role>.pem, <role>.key      one certificate per role, common name = role,
#                               signed by the CA, usable as TLS client and server
#
# Roles (default: all): router supervisor ingest estimator pointing gimbal zoom
# logger viz operator viewer. Identities are per ROLE, not per host: pointing
# and gimbal share the tripod but hold different certificates, and the
# routers' access control grants rights by certificate common name.
#
# An existing CA in OUT_DIR is reused (so a lost or new role certificate can
# be made later without re-issuing the others); existing role certificates
# are replaced.
#
# Environment:
#   DAYS=825             validity of the role certificates (the CA: DAYS*4)
#   ROUTER_SANS=...      subjectAltName of the router certificate: every name
#                        and address clients and other routers use to reach a
#                        router (verify_name_on_connect checks it). Default:
#                        DNS:localhost,IP:127.0.0.1,DNS:mast,DNS:tripod,DNS:laptop,
#                        IP:192.168.50.10,IP:192.168.50.11,IP:192.168.50.12
#   CA_NAME="tracker CA" common name of the CA (a second site: another name)
set -eu

if [ $# -lt 1 ] || [ "$1" = "-h" ] || [ "$1" = "--help" ]; then
    sed -n '2,30p' "$0" | sed 's/^# \{0,1\}//'
    exit 2
fi
OUT=$1
shift
ROLES=${*:-"router supervisor ingest estimator pointing gimbal zoom optical logger viz operator viewer"}
DAYS=${DAYS:-825}
CA_NAME=${CA_NAME:-tracker CA}
ROUTER_SANS=${ROUTER_SANS:-DNS:localhost,IP:127.0.0.1,DNS:mast,DNS:tripod,DNS:laptop,IP:192.168.50.10,IP:192.168.50.11,IP:192.168.50.12}

command -v openssl >/dev/null || { echo "make-certs.sh: openssl not found" >&2; exit 1; }
mkdir -p "$OUT"
umask 077
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT

for r in $ROLES; do
    case $r in
        *[!A-Za-z0-9_-]*|"") echo "make-certs.sh: role '$r': letters, digits, '_', '-' only" >&2; exit 2 ;;
    esac
done

if [ ! -f "$OUT/ca.key" ] || [ ! -f "$OUT/ca.pem" ]; then
    openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$OUT/ca.key" 2>/dev/null
    openssl req -x509 -new -key "$OUT/ca.key" -sha256 -days $((DAYS * 4)) \
        -subj "/O=beacon tracker/CN=$CA_NAME" \
        -addext "basicConstraints=critical,CA:TRUE,pathlen:0" \
        -addext "keyUsage=critical,keyCertSign,cRLSign" \
        -addext "subjectKeyIdentifier=hash" \
        -out "$OUT/ca.pem"
    echo "made CA $OUT/ca.pem ($CA_NAME)"
else
    echo "reusing CA $OUT/ca.pem"
fi

for r in $ROLES; do
    if [ "$r" = router ]; then
        sans=$ROUTER_SANS
    else
        sans="DNS:$r"
    fi
    cat > "$TMP/ext.cnf" <<EOF
basicConstraints=critical,CA:FALSE
keyUsage=critical,digitalSignature,keyEncipherment
extendedKeyUsage=serverAuth,clientAuth
subjectAltName=$sans
subjectKeyIdentifier=hash
authorityKeyIdentifier=keyid
EOF
    openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$OUT/$r.key" 2>/dev/null
    openssl req -new -key "$OUT/$r.key" -subj "/O=beacon tracker/CN=$r" -out "$TMP/$r.csr"
    openssl x509 -req -in "$TMP/$r.csr" -CA "$OUT/ca.pem" -CAkey "$OUT/ca.key" \
        -set_serial "0x$(openssl rand -hex 15)" -days "$DAYS" -sha256 -extfile "$TMP/ext.cnf" \
        -out "$OUT/$r.pem" 2>/dev/null
    openssl verify -CAfile "$OUT/ca.pem" "$OUT/$r.pem" >/dev/null
    echo "made $OUT/$r.pem (CN=$r)"
done
chmod 644 "$OUT"/*.pem
chmod 600 "$OUT"/*.key
