#!/usr/bin/env bash
# tests/test_screenshot.py: a Vulkan driver that renders on the CPU (Mesa's llvmpipe) for the
# headless Rerun viewer (`flowform view --screenshot`; it needs no X server). Idempotent.
set -euo pipefail
if ! ls /usr/share/vulkan/icd.d/lvp_icd*.json >/dev/null 2>&1; then
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq --no-install-recommends mesa-vulkan-drivers libvulkan1 >/dev/null
fi
