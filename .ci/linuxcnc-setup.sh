#!/bin/sh
# LinuxCNC for flankcam's post-processor tests (tests/test_linuxcnc.py), Debian 12 (bookworm).
# Installs the uspace build (rs274 standalone interpreter + headless simulation) and creates
# the non-root user the simulation runs as (LinuxCNC refuses to run its realtime as root).
# Idempotent; needs root. Usage: sh .ci/linuxcnc-setup.sh
set -eu
if ! command -v rs274 >/dev/null 2>&1 || ! command -v linuxcnc >/dev/null 2>&1; then
    apt-get update
    DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends linuxcnc-uspace
fi
SIM_USER="${FLANKCAM_LINUXCNC_USER:-flankcam-sim}"
if ! id "$SIM_USER" >/dev/null 2>&1; then
    useradd --create-home --shell /bin/sh "$SIM_USER"
fi
# a stale shared-memory segment of an earlier run makes the next one fail (shmget EACCES)
if command -v ipcs >/dev/null 2>&1; then
    for id in $(ipcs -m | awk -v u="$SIM_USER" '$3 == u {print $2}'); do ipcrm -m "$id" || true; done
fi
echo "linuxcnc-setup: rs274=$(command -v rs274) linuxcnc=$(command -v linuxcnc) user=$SIM_USER"
