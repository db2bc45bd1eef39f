#!/bin/sh
# Install antishuffle from a copy of the checkout into its own virtual environment.
#
#     docker/install.sh SRC PREFIX        e.g. docker/install.sh /src /opt/antishuffle
#
# The one install procedure of both images: the Dockerfile runs it (packages from PyPI),
# and scripts/vm/run-vm-test runs it in the VM's root file system before boot (the guest
# has no network: PIP_NO_INDEX=1 and PIP_FIND_LINKS point pip at wheels fetched on the
# host).  Needs python3 with the venv module (Debian: python3-venv).
set -eu
if [ "$#" -ne 2 ]; then
    echo "usage: $0 SRC PREFIX" >&2
    exit 2
fi
src=$1
prefix=$2
python3 -m venv "$prefix"
cd "$src"
"$prefix/bin/pip" install --no-cache-dir --disable-pip-version-check .
"$prefix/bin/antishuffle" --version
