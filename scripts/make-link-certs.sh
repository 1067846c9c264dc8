#!/usr/bin/env bash
# Make the TLS certificates of one robot pair's link: a CA, and a key + certificate for the ground
# and each robot, signed by it (mutual TLS; Zenoh's access control matches the certificates' common
# names "ground", "robot1", "robot2" to what each may publish -- see mission/link/settings.py).
#
#   scripts/make-link-certs.sh OUTDIR [ground=HOST] [robot1=HOST] [robot2=HOST]
#
# HOST is the IP address (or DNS name) the others connect to (default: 192.168.1.10, .11, .12, as in
# config/*.yaml); it goes into the certificate's subjectAltName, which TLS checks. Then copy to each
# computer, e.g. to /etc/litter/tls/ (the paths config/*.yaml use):
#   ground: ca.pem ground.pem ground-key.pem      robot1: ca.pem robot1.pem robot1-key.pem   (likewise robot2)
# Keep ca-key.pem OFF the robots (whoever holds it can make certificates the pair trusts); the private
# keys are written mode 600. Certificates are valid for DAYS days (default 825), EC P-256.
# Needs the openssl command. A second pair sharing the network gets its own OUTDIR (its own CA).
set -euo pipefail

if [[ $# -lt 1 || "$1" == -h || "$1" == --help ]]; then
  sed -n '2,15p' "$0" | sed 's/^# \{0,1\}//'
  exit 2
fi
out=$1; shift
declare -A host=([ground]=192.168.1.10 [robot1]=192.168.1.11 [robot2]=192.168.1.12)
for arg in "$@"; do
  name=${arg%%=*}; value=${arg#*=}
  if [[ -z ${host[$name]+x} || "$arg" != *=* || -z "$value" ]]; then
    echo "make-link-certs: bad argument '$arg' (expected ground=HOST, robot1=HOST or robot2=HOST)" >&2
    exit 2
  fi
  host[$name]=$value
done
days=${DAYS:-825}
command -v openssl >/dev/null || { echo "make-link-certs: the openssl command is needed" >&2; exit 2; }
mkdir -p "$out"
cd "$out"
umask 077
ec=(-newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes)
if [[ ! -f ca.pem ]]; then
  openssl req -x509 "${ec[@]}" -keyout ca-key.pem -out ca.pem -days "$days" -subj "/CN=litter-link-ca" \
    -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" 2>/dev/null
  echo "made the CA: $out/ca.pem (keep $out/ca-key.pem off the robots)"
fi
for name in ground robot1 robot2; do
  h=${host[$name]}
  if [[ $h =~ ^[0-9.]+$ || $h == *:* ]]; then san="IP:$h"; else san="DNS:$h"; fi
  printf 'subjectAltName=%s\nextendedKeyUsage=serverAuth,clientAuth\nbasicConstraints=CA:FALSE\n' "$san" > "$name.ext"
  openssl req "${ec[@]}" -keyout "$name-key.pem" -out "$name.csr" -subj "/CN=$name" 2>/dev/null
  openssl x509 -req -in "$name.csr" -CA ca.pem -CAkey ca-key.pem -CAcreateserial -out "$name.pem" \
    -days "$days" -extfile "$name.ext" 2>/dev/null
  rm -f "$name.csr" "$name.ext"
  chmod 600 "$name-key.pem"; chmod 644 "$name.pem"
  echo "made $out/$name.pem (CN=$name, $san) and $out/$name-key.pem"
done
chmod 644 ca.pem
