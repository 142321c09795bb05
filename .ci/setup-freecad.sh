#!/bin/sh
# FreeCAD (Debian 12: 0.20.2, `freecadcmd` runs scripts headless) for tests/test_cad.py: a
# second real CAD program opens the STEP and IGES files flankcam writes. About 200 packages
# (Qt); run as root in CI before the test command.
set -eu
if command -v freecadcmd >/dev/null 2>&1; then
    exit 0
fi
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y --no-install-recommends freecad-python3
