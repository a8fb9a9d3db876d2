#!/usr/bin/env bash
# System packages the optional extras and the tests need (Debian/Ubuntu): libusb-1.0 for
# pyrealsense2; chromium + chromium-driver for the browser tests of `egagrasp label`
# (tests/label, driven through /usr/bin/chromedriver: nothing is downloaded at test time).
# A no-op when they are present; needs root (or sudo) only when something is missing.
set -euo pipefail
need=()
ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so' || need+=(libusb-1.0-0)
[ -x /usr/bin/chromium ] || need+=(chromium)
[ -x /usr/bin/chromedriver ] || need+=(chromium-driver)
[ ${#need[@]} -eq 0 ] && exit 0
if ! command -v apt-get >/dev/null; then
    echo "system-deps: please install ${need[*]} with your package manager" >&2
    exit 0
fi
sudo=""
[ "$(id -u)" -eq 0 ] || sudo="sudo"
$sudo apt-get update -qq && $sudo apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null
