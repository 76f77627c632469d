#!/usr/bin/env bash
# Makes the secrets the robot and laptop profiles read (docker-compose.yml, "secrets"): a CA, the robot's
# and the laptop's TLS certificates, one random password per Zenoh user and the robot router's user
# dictionary, an .env line with the laptop's password and zenoh-bridge-ros2dds's config with its login.
# Nothing here is committed (deploy/secrets/ is ignored).
#
#   deploy/make-secrets.sh [OUT_DIR] [ROBOT_NAME ...]     (default: deploy/secrets robot.local)
#
# Copy OUT_DIR to both machines; the laptop needs ca.pem, laptop-*.pem and the .env line.
set -euo pipefail
out="${1:-$(dirname "$0")/secrets}"
shift || true
names=("${@:-robot.local}")
users=(sim ros2 ros2dds perception mapping planner llm laptop operator console)
mkdir -p "$out"
umask 077

san=""
for name in "${names[@]}"; do
  if [[ "$name" =~ ^[0-9.]+$ ]]; then san+="IP:$name,"; else san+="DNS:$name,"; fi
done

openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -days 3650 -subj "/CN=lfg-nav CA" \
  -keyout "$out/ca-key.pem" -out "$out/ca.pem" 2>/dev/null
issue() {  # issue NAME SAN: a v3 leaf certificate (rustls takes no other) for TLS server and client use
  openssl req -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -subj "/CN=$1" \
    -keyout "$out/$1-key.pem" -out "$out/$1.csr" 2>/dev/null
  openssl x509 -req -in "$out/$1.csr" -CA "$out/ca.pem" -CAkey "$out/ca-key.pem" -CAcreateserial -days 825 \
    -out "$out/$1-cert.pem" -extfile <(printf '%s\n' "basicConstraints=CA:FALSE" "keyUsage=digitalSignature" \
      "extendedKeyUsage=serverAuth,clientAuth" "subjectAltName=$2") 2>/dev/null
  rm -f "$out/$1.csr"
}
issue robot "${san%,}"
issue laptop DNS:laptop

: > "$out/zenoh-users.txt"
for user in "${users[@]}"; do
  password="$(openssl rand -hex 16)"
  printf '%s' "$password" > "$out/$user-password"
  printf '%s:%s\n' "$user" "$password" >> "$out/zenoh-users.txt"
done
printf 'LFG_ZENOH_LAPTOP_PASSWORD=%s\n' "$(cat "$out/laptop-password")" > "$out/laptop.env"
# zenoh-bridge-ros2dds reads its login from its own config file: a client of the robot's router on loopback
cat > "$out/ros2dds.json5" <<EOF
{
  "mode": "client",
  "connect": { "endpoints": ["tcp/127.0.0.1:7447"] },
  "scouting": { "multicast": { "enabled": false } },
  "transport": { "auth": { "usrpwd": { "user": "ros2dds", "password": "$(cat "$out/ros2dds-password")" } } }
}
EOF
echo "secrets in $out (robot certificate for: ${names[*]})"
