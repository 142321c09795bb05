#!/bin/sh
# Headless Chromium for tests/test_report_browser.py (renders the overcut report offline).
# Debian 12: the `chromium` package; run as root in CI before the test command.
set -eu
if command -v chromium >/dev/null 2>&1; then
    exit 0
fi
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y --no-install-recommends chromium
