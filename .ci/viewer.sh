#!/usr/bin/env bash
# The viewer screenshot test (tests/test_screenshot.py): an X server without a display (Xvfb)
# and a Vulkan driver that renders on the CPU (Mesa's llvmpipe). Idempotent.
set -euo pipefail
need=()
command -v Xvfb >/dev/null || need+=(xvfb)
ls /usr/share/vulkan/icd.d/lvp_icd*.json >/dev/null 2>&1 || need+=(mesa-vulkan-drivers)
if [ ${#need[@]} -gt 0 ]; then
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null
fi
