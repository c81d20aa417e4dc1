#!/bin/sh
# Build the Bokeh Booth appliance image: a Debian 12 (bookworm) root file system with sway and seatd, the
# PyInstaller bundle in /opt/bokeh-booth and the integration files of system/, then a GPT disk
# image with an EFI boot partition, the read-only root and the data partition.
#
#   packaging/build-image.sh             (`make image`; run `make bundle` first; needs root)
#
# Output (below BUILD, default build/):
#   rootfs/                  the root file system (the data partition's mount point left empty)
#   data/                    the initial contents of the data partition (/var/lib/bokeh-booth)
#   bokeh-booth-rootfs.tar.zst  the root file system as a tarball (.tar.gz without zstd)
#   bokeh-booth.img          the disk image (unless NO_DISK=1): p1 ESP (systemd-boot, kernel),
#                            p2 ext4 "bokeh-root", p3 ext4 "bokeh-data". Built from file system
#                            images (mkfs.ext4 -d, mtools) placed at their offsets, so no loop
#                            device and no mount is needed.
#
# Why debootstrap plus a chroot-free install step: debootstrap works here (root in a container);
# mkosi (bookworm has v14) and debos want a VM or user namespaces and systemd-nspawn/fakemachine
# this container does not provide, and everything after debootstrap is file copies plus
# `systemctl --root` / `systemd-sysusers --root` (system/install.sh), which need no chroot.
#
# Environment:
#   MIRROR    Debian mirror; default: the one this machine's apt uses for bookworm (apt-cache policy)
#   BUILD     output folder (default build)      DIST  bundle folder parent (default dist)
#   NO_KERNEL=1  leave out linux-image-amd64 and systemd-boot (a root file system for a container
#                or for packaging/rpi/); implies NO_DISK=1
#   NO_DISK=1    stop after the root file system and its tarball
#   FRESH_BASE=1 debootstrap again even when build/base matches the package list
#   BASE_ONLY=1  make (or check) the Debian base in build/base and stop (no bundle needed)
#   NO_TARBALL=1 skip the root file system tarball (iterating on the disk image)
set -eu

ROOT=$(cd "$(dirname "$0")/.." && pwd)
cd "$ROOT"
BUILD=${BUILD:-build}
DIST=${DIST:-dist}
ROOTFS="$BUILD/rootfs"
DATA="$BUILD/data"
SUITE=bookworm
ARCH=amd64
BUNDLE="$DIST/bokeh-booth"
NO_KERNEL=${NO_KERNEL:-0}
NO_DISK=${NO_DISK:-0}
[ "$NO_KERNEL" = 1 ] && NO_DISK=1

say() { echo "image: $*"; }
die() { echo "image: error: $*" >&2; exit 1; }
paths_value() { sed -n "s/^$1 *= *\"\(.*\)\"/\1/p" system/paths.toml; }

[ "$(id -u)" -eq 0 ] || die "needs root (debootstrap, file ownership in the image)"
for tool in debootstrap systemctl systemd-sysusers systemd-tmpfiles mkfs.ext4 debugfs python3; do
    command -v "$tool" >/dev/null || die "$tool not found (apt-get install debootstrap systemd e2fsprogs)"
done
if [ "$NO_DISK" != 1 ]; then
    for tool in sfdisk mkfs.vfat mcopy mmd; do
        command -v "$tool" >/dev/null || die "$tool not found (apt-get install fdisk dosfstools mtools), or NO_DISK=1"
    done
fi
INSTALL_DIR=$(paths_value install_dir)
EXECUTABLE=$(paths_value executable)
DATA_DIR=$(paths_value data_dir)
[ "${BASE_ONLY:-0}" = 1 ] || [ -x "$BUNDLE/$(basename "$EXECUTABLE")" ] || die "no bundle at $BUNDLE: run 'make bundle' first"

if [ -z "${MIRROR:-}" ]; then
    MIRROR=$(apt-cache policy | awk -v s="$SUITE/main" '$3 == s && $2 ~ /^https?:/ { print $2; exit }')
    [ -n "$MIRROR" ] || die "no $SUITE mirror in this machine's apt sources; set MIRROR="
fi

# debootstrap mounts /proc and /sys in the tree while it runs; a failed run can leave them
# mounted. Never delete or pack through a mount: unmount (innermost first) or stop.
unmount_below() {
    [ -d "$1" ] || return 0
    top=$(cd "$1" && pwd -P)
    awk -v top="$top" '$2 == top || index($2, top "/") == 1 { print $2 }' /proc/mounts | sort -r |
        while read -r mount_point; do umount "$mount_point" || umount -l "$mount_point"; done
    if awk -v top="$top" '$2 == top || index($2, top "/") == 1 { found = 1 } END { exit !found }' /proc/mounts; then
        die "file systems are still mounted below $top"
    fi
}

started=$(date +%s)
step() { say "[$(( $(date +%s) - started )) s] $*"; }

# --- 1. Debian base and the appliance's packages ------------------------------------------------
PACKAGES=$(sed 's/#.*//' packaging/image/packages.txt | tr -s ' \n' ',' | sed 's/^,//; s/,$//')
if [ "$NO_KERNEL" != 1 ]; then
    PACKAGES="$PACKAGES,linux-image-$ARCH,initramfs-tools,systemd-boot"
fi
# The Debian base is kept in $BUILD/base and reused while the package list, suite and mirror are
# the same (debootstrap is most of the build's 5-8 min); FRESH_BASE=1 always makes a new one.
BASE="$BUILD/base"
BASE_KEY="$SUITE $ARCH $MIRROR $PACKAGES"
unmount_below "$ROOTFS"
unmount_below "$BASE"
rm -rf --one-file-system "$ROOTFS" "$DATA"
if [ "${FRESH_BASE:-0}" != 1 ] && [ -d "$BASE" ] && [ "$(cat "$BUILD/base.key" 2>/dev/null)" = "$BASE_KEY" ]; then
    step "reusing the Debian base $BASE (same packages; FRESH_BASE=1 to rebuild it)"
else
    step "debootstrap $SUITE ($ARCH, minbase) from $MIRROR into $BASE"
    rm -rf --one-file-system "$BASE" "$BUILD/base.key"
    mkdir -p "$BASE" "$BUILD/debootstrap-cache"
    debootstrap --variant=minbase --arch="$ARCH" --include="$PACKAGES" \
        --cache-dir="$(cd "$BUILD/debootstrap-cache" && pwd)" "$SUITE" "$BASE" "$MIRROR" \
        >"$BUILD/debootstrap.log" 2>&1 || { unmount_below "$BASE"; tail -n 30 "$BUILD/debootstrap.log" >&2; die "debootstrap failed (log: $BUILD/debootstrap.log)"; }
    unmount_below "$BASE"
    # Keep no trace of the build machine's mirror or of package caches on the appliance.
    : >"$BASE/etc/apt/sources.list"
    rm -rf "$BASE"/var/cache/apt/archives/*.deb "$BASE"/var/lib/apt/lists/*
    printf '%s' "$BASE_KEY" >"$BUILD/base.key"
fi
[ "${BASE_ONLY:-0}" = 1 ] && { step "done (BASE_ONLY=1: the Debian base only)"; exit 0; }
cp -a "$BASE" "$ROOTFS"

# --- 2. The application, system/, the data partition's tree (packaging/image/stage-rootfs.sh) --
step "stage: $BUNDLE -> $INSTALL_DIR, system/install.sh, data tree -> $DATA"
packaging/image/stage-rootfs.sh "$ROOTFS" "$BUNDLE" "$DATA"

# --- 3. Inspection: what tests/packaging/test_image_rootfs.py checks, on the real tree -----------
step "inspect $ROOTFS"
python3 packaging/image/inspect_rootfs.py "$ROOTFS" --data "$DATA" || die "the root file system failed inspection"

# zstd on all cores when present (gzip of the 1.5 GB tree takes minutes on 2 cores).
rm -f "$BUILD"/bokeh-booth-rootfs.tar.*
if command -v zstd >/dev/null; then
    TARBALL="$BUILD/bokeh-booth-rootfs.tar.zst"; COMPRESS="zstd -q -T0 -6"
else
    TARBALL="$BUILD/bokeh-booth-rootfs.tar.gz"; COMPRESS="gzip -6"
fi
if [ "${NO_TARBALL:-0}" != 1 ]; then
    step "tarball $TARBALL"
    tar --numeric-owner --xattrs -C "$ROOTFS" -cf - . | $COMPRESS >"$TARBALL"
    say "rootfs $(du -sh "$ROOTFS" | cut -f1), tarball $(du -h "$TARBALL" | cut -f1)"
fi

if [ "$NO_DISK" = 1 ]; then
    step "done (no disk image: NO_DISK=1)"
    exit 0
fi

# --- 4. The disk image --------------------------------------------------------------------------
MiB=1048576
ESP_MIB=256
ROOT_MIB=$(( $(du -sm "$ROOTFS" | cut -f1) * 13 / 10 + 256 ))  # 30 % + 256 MiB free: ext4 metadata
DATA_MIB=512                                                   # grown to the card at first boot
step "disk image: ESP $ESP_MIB MiB, root $ROOT_MIB MiB, data $DATA_MIB MiB"

# ESP: systemd-boot as the removable-media boot loader, the kernel, its initramfs, one entry.
KERNEL=$(ls "$ROOTFS"/boot/vmlinuz-* | sort -V | tail -n 1)
INITRD=$(ls "$ROOTFS"/boot/initrd.img-* | sort -V | tail -n 1)
ESP="$BUILD/esp.vfat"
rm -f "$ESP"
mkfs.vfat -C -F 32 -n ESP "$ESP" $((ESP_MIB * 1024)) >/dev/null
mmd -i "$ESP" ::/EFI ::/EFI/BOOT ::/loader ::/loader/entries
mcopy -i "$ESP" "$ROOTFS/usr/lib/systemd/boot/efi/systemd-bootx64.efi" ::/EFI/BOOT/BOOTX64.EFI
mcopy -i "$ESP" "$KERNEL" ::/vmlinuz
mcopy -i "$ESP" "$INITRD" ::/initrd.img
# The last console= is /dev/console: the serial port gets the kernel's and (journald's
# ForwardToConsole) the journal's messages, for diagnosis in the field without a login.
printf 'default bokeh-booth.conf\ntimeout 0\neditor no\n' >"$BUILD/loader.conf"
printf 'title Bokeh Booth\nlinux /vmlinuz\ninitrd /initrd.img\noptions root=LABEL=bokeh-root ro quiet console=tty0 console=ttyS0,115200n8\n' >"$BUILD/entry.conf"
mcopy -i "$ESP" "$BUILD/loader.conf" ::/loader/loader.conf
mcopy -i "$ESP" "$BUILD/entry.conf" ::/loader/entries/bokeh-booth.conf

# Root and data: ext4 file systems populated from the trees (labels as system/fstab expects).
mkfs.ext4 -q -F -L bokeh-root -d "$ROOTFS" "$BUILD/root.ext4" "${ROOT_MIB}M"
mkfs.ext4 -q -F -L bokeh-data -d "$DATA" "$BUILD/data.ext4" "${DATA_MIB}M"
# mkfs.ext4 -d leaves the file system's top folder root's 0755; it is the data folder itself
# (tmpfiles.d: the kiosk user's, 0750). tmpfiles would fix it at boot; make the image right.
data_mode=$(stat -c '%a' "$DATA") data_uid=$(stat -c '%u' "$DATA") data_gid=$(stat -c '%g' "$DATA")
debugfs -w -R "sif / mode 040$data_mode" "$BUILD/data.ext4" >/dev/null 2>&1
debugfs -w -R "sif / uid $data_uid" "$BUILD/data.ext4" >/dev/null 2>&1
debugfs -w -R "sif / gid $data_gid" "$BUILD/data.ext4" >/dev/null 2>&1

IMG="$BUILD/bokeh-booth.img"
rm -f "$IMG"
truncate -s $(( (1 + ESP_MIB + ROOT_MIB + DATA_MIB + 1) * MiB )) "$IMG"
sfdisk --quiet "$IMG" <<EOF
label: gpt
start=1MiB, size=${ESP_MIB}MiB, type=uefi, name=esp
size=${ROOT_MIB}MiB, type=4f68bce3-e8cd-4db1-96e7-fbcaf984b709, name=bokeh-root
size=${DATA_MIB}MiB, type=linux, name=bokeh-data
EOF
dd if="$ESP" of="$IMG" bs=1M seek=1 conv=notrunc,sparse status=none
dd if="$BUILD/root.ext4" of="$IMG" bs=1M seek=$((1 + ESP_MIB)) conv=notrunc,sparse status=none
dd if="$BUILD/data.ext4" of="$IMG" bs=1M seek=$((1 + ESP_MIB + ROOT_MIB)) conv=notrunc,sparse status=none
rm -f "$ESP" "$BUILD/root.ext4" "$BUILD/data.ext4" "$BUILD/loader.conf" "$BUILD/entry.conf"
step "done: $IMG ($(du -h --apparent-size "$IMG" | cut -f1), $(du -h "$IMG" | cut -f1) on disk)"
