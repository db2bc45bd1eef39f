#!/bin/sh
# Create the virtual CAN interface the containers use, on the host (containers on host
# networking see it).  Idempotent: an existing interface is only brought up.
#
#     sudo docker/setup-vcan.sh [NAME]        (default vcan0)
set -eu
name=${1:-vcan0}

if [ "$(id -u)" -ne 0 ]; then
    echo "setup-vcan: run as root (sudo $0 $name)" >&2
    exit 1
fi
if ! command -v ip >/dev/null 2>&1; then
    echo "setup-vcan: 'ip' not found: install iproute2" >&2
    exit 1
fi

if [ ! -d /sys/module/vcan ]; then
    if ! err=$(modprobe vcan 2>&1); then
        echo "setup-vcan: cannot load the kernel module 'vcan' (kernel $(uname -r)): ${err:-modprobe failed}" >&2
        echo "  On Debian/Ubuntu it comes with the stock kernel package (linux-image-amd64 or" >&2
        echo "  linux-modules-extra-$(uname -r)); 'cloud' kernels often leave CAN out." >&2
        echo "  Inside a container or a VM without the module, SocketCAN cannot work." >&2
        exit 1
    fi
fi

if ip link show "$name" >/dev/null 2>&1; then
    kind=$(ip -details link show "$name" | sed -n 's/^ *\(vcan\) .*/\1/p')
    if [ "$kind" != vcan ]; then
        echo "setup-vcan: $name exists and is not a vcan interface" >&2
        exit 1
    fi
    echo "setup-vcan: $name exists"
else
    ip link add dev "$name" type vcan
    echo "setup-vcan: created $name"
fi
ip link set up "$name"
echo "setup-vcan: $name is up"
