#!/bin/sh
# Install polyprune as a systemd service on a Raspberry Pi (Raspberry Pi OS Bookworm).
#
#   sudo deploy/install.sh            from a checkout of the repository
#
# Creates the `polyprune` user (groups dialout, gpio, spi), a virtual environment in
# /opt/polyprune/venv with polyprune and lgpio, /etc/polyprune/config.toml (from the
# example, if absent), the MQTT accounts and ACL for mosquitto, and enables the service.
# Run it again to upgrade: existing configuration and passwords are kept.
set -eu

PREFIX=${PREFIX:-/opt/polyprune}
ETC=/etc/polyprune
SRC=$(cd "$(dirname "$0")/.." && pwd)

if [ "$(id -u)" -ne 0 ]; then
    echo "install.sh: run as root (sudo deploy/install.sh)" >&2
    exit 1
fi

apt-get install -y python3-venv mosquitto mosquitto-clients

getent group gpio >/dev/null || groupadd --system gpio
getent group spi >/dev/null || groupadd --system spi
if ! id polyprune >/dev/null 2>&1; then
    useradd --system --home-dir /var/lib/polyprune --no-create-home \
        --shell /usr/sbin/nologin --groups dialout,gpio,spi polyprune
else
    usermod -a -G dialout,gpio,spi polyprune
fi

python3 -m venv "$PREFIX/venv"
"$PREFIX/venv/bin/pip" install --upgrade pip
"$PREFIX/venv/bin/pip" install "$SRC" lgpio
mkdir -p "$PREFIX/models"
if [ -d "$SRC/models" ]; then
    cp -r "$SRC/models/." "$PREFIX/models/"
fi

install -d -m 0750 -o root -g polyprune "$ETC"
if [ ! -f "$ETC/config.toml" ]; then
    install -m 0640 -o root -g polyprune "$SRC/deploy/config.example.toml" "$ETC/config.toml"
    echo "install.sh: edit $ETC/config.toml (garden, hardware, camera) before starting"
fi

# MQTT accounts: the service's password goes to its systemd credential, the operator's and
# the viewer's to files only root can read. No password is ever on a command line (ps shows
# those) or on the terminal: the password file is written in plain text with umask 077 and
# hashed in place by `mosquitto_passwd -U`. Existing password files are kept.
PASSWD=/etc/mosquitto/polyprune.passwd
if [ ! -f "$PASSWD" ]; then
    (
        umask 077
        service_pw=$(head -c 24 /dev/urandom | base64 | tr -d '/+=')
        operator_pw=$(head -c 24 /dev/urandom | base64 | tr -d '/+=')
        viewer_pw=$(head -c 24 /dev/urandom | base64 | tr -d '/+=')
        printf 'polyprune:%s\noperator:%s\nviewer:%s\n' \
            "$service_pw" "$operator_pw" "$viewer_pw" > "$PASSWD"
        mosquitto_passwd -U "$PASSWD"
        printf '%s\n' "$service_pw" > "$ETC/mqtt_password"
        printf '%s\n' "$operator_pw" > "$ETC/mqtt_operator_password"
        printf '%s\n' "$viewer_pw" > "$ETC/mqtt_viewer_password"
    )
    chown root:mosquitto "$PASSWD"
    chmod 0640 "$PASSWD"
    echo "install.sh: MQTT passwords: operator in $ETC/mqtt_operator_password, viewer in"
    echo "install.sh: $ETC/mqtt_viewer_password (root only: sudo cat ...)"
fi
[ -f "$ETC/mqtt_password" ] || install -m 0600 /dev/null "$ETC/mqtt_password"
install -m 0644 "$SRC/deploy/mosquitto/polyprune.acl" /etc/mosquitto/polyprune.acl
install -m 0644 "$SRC/deploy/mosquitto/polyprune.conf" /etc/mosquitto/conf.d/polyprune.conf
systemctl restart mosquitto

install -m 0644 "$SRC/deploy/polyprune.service" /etc/systemd/system/polyprune.service
systemctl daemon-reload
"$PREFIX/venv/bin/polyprune" check-config "$ETC/config.toml" || {
    echo "install.sh: fix $ETC/config.toml, then: systemctl enable --now polyprune" >&2
    exit 1
}
systemctl enable --now polyprune
echo "install.sh: polyprune is running; watch it with: journalctl -fu polyprune"
echo "install.sh: until the values check-config lists as 'not commissioned' are measured"
echo "install.sh: and marked in $ETC/config.toml, it reports not-commissioned and moves nothing"
