#!/bin/sh
# Install the operating-system integration in system/ into an image's root tree.
#
#   system/install.sh DESTDIR
#
# Run by the image build (packaging/) after the Debian packages and the application bundle are
# in DESTDIR, and by tests/system/test_system_files.py on a temporary root. Offline: it uses
# systemctl --root and systemd-sysusers --root, which change files under DESTDIR only.
# Needs: install(1), systemctl, systemd-sysusers (Debian package "systemd").
set -eu

if [ "$#" -ne 1 ] || [ -z "$1" ]; then
    echo "usage: $0 DESTDIR" >&2
    exit 2
fi
DESTDIR=$1
SRC=$(cd "$(dirname "$0")" && pwd)

if [ ! -d "$DESTDIR" ]; then
    echo "$0: DESTDIR $DESTDIR is not a directory" >&2
    exit 2
fi

put() { # put MODE SOURCE DESTINATION
    install -D -m "$1" "$SRC/$2" "$DESTDIR$3"
}

put 0644 systemd/bokeh-booth-kiosk.service   /usr/lib/systemd/system/bokeh-booth-kiosk.service
put 0644 sysusers.d/bokeh-booth.conf         /usr/lib/sysusers.d/bokeh-booth.conf
put 0644 tmpfiles.d/bokeh-booth.conf         /usr/lib/tmpfiles.d/bokeh-booth.conf
put 0644 modules-load.d/bokeh-booth.conf     /usr/lib/modules-load.d/bokeh-booth.conf
put 0644 journald.conf.d/bokeh-booth.conf    /usr/lib/systemd/journald.conf.d/bokeh-booth.conf
put 0644 logind.conf.d/bokeh-booth.conf      /usr/lib/systemd/logind.conf.d/bokeh-booth.conf
put 0644 sysctl.d/50-bokeh-booth.conf        /usr/lib/sysctl.d/50-bokeh-booth.conf
put 0644 udev/70-bokeh-booth.rules           /usr/lib/udev/rules.d/70-bokeh-booth.rules
put 0644 polkit/50-bokeh-booth-udisks.rules  /usr/share/polkit-1/rules.d/50-bokeh-booth-udisks.rules
put 0644 fstab                               /etc/fstab

# The default configuration (system_config in paths.toml), once the application ships one.
if [ -f "$SRC/config/config.toml" ]; then
    put 0644 config/config.toml /etc/bokeh-booth/config.toml
fi

# Raspberry Pi firmware: only on an image that has a firmware partition tree (also the only image
# with a "bootfs" partition: the PC image has none, and a line for it would cost a 90 s timeout).
config_txt="$DESTDIR/boot/firmware/config.txt"
if [ -f "$config_txt" ]; then
    grep -q '^LABEL=bootfs' "$DESTDIR/etc/fstab" ||
        printf '%s\n' 'LABEL=bootfs         /boot/firmware         vfat   ro,noexec,nosuid,nodev,nofail,umask=0077                               0      2' >>"$DESTDIR/etc/fstab"
    put 0644 boot/config.txt.d/i2c-gpio.txt /boot/firmware/bokeh-booth-i2c.txt
    grep -qx 'include bokeh-booth-i2c.txt' "$config_txt" ||
        printf '\n# Bokeh Booth: focus motor I2C bus (system/boot/config.txt.d/i2c-gpio.txt)\ninclude bokeh-booth-i2c.txt\n' >>"$config_txt"
fi

# The kiosk account must be in the image's /etc/passwd: the root is read-only at run time, so
# systemd-sysusers.service could not add it at boot.
systemd-sysusers --root="$DESTDIR" "$DESTDIR/usr/lib/sysusers.d/bokeh-booth.conf"

# Mount points on the read-only root for what fstab puts there (the journal on the data
# partition, tmpfs state folders).
install -d -m 0755 "$DESTDIR/var/log/journal" "$DESTDIR/var/lib/systemd" "$DESTDIR/var/lib/udisks2"
# Login records go to RAM: on the read-only root systemd-update-utmp could not write them.
for record in wtmp btmp lastlog; do
    ln -sfn "/run/$record" "$DESTDIR/var/log/$record"
done

# Boot into the kiosk; tty1 is the kiosk's, not a login prompt's. seatd gives sway its seat.
systemctl --root="$DESTDIR" --quiet enable seatd.service
systemctl --root="$DESTDIR" --quiet enable bokeh-booth-kiosk.service
systemctl --root="$DESTDIR" --quiet set-default graphical.target
systemctl --root="$DESTDIR" --quiet mask getty@tty1.service
# No login prompt on any other terminal either, and Ctrl+Alt+Del on a keyboard does not reboot.
systemctl --root="$DESTDIR" --quiet mask autovt@.service ctrl-alt-del.target
# The serial console (console=ttyS0 on the PC image) is for reading boot and journal messages in
# the field; no login prompt there (every account is locked anyway).
systemctl --root="$DESTDIR" --quiet mask serial-getty@.service

# gvfs's volume monitors claim cameras (gphoto2: PTP; mtp: cameras that also speak MTP) for a
# file manager, and then libgphoto2 cannot claim the USB interface. Mask them for every user
# session (the kiosk user's session starts a user manager): /etc/systemd/user/NAME -> /dev/null.
systemctl --root="$DESTDIR" --global --quiet mask \
    gvfs-gphoto2-volume-monitor.service gvfs-mtp-volume-monitor.service
