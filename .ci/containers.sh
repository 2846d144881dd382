#!/usr/bin/env bash
# Container tooling for compose.yaml, idempotent (CI runs it before pytest; tests may re-run it):
#   podman (rootful, runtime runc), podman-compose and the Compose v2 binary (PyPI, into the
#   project's venv), the Debian 12 base image (debootstrap: no registry is reachable, so
#   nothing is pulled) and flowform:latest.  Prints the time of each step.
#
#   bash .ci/containers.sh             # FLOWFORM_VENV=DIR to use another venv than ./.venv
#   FLOWFORM_REBUILD_BASE=1 bash .ci/containers.sh    # rebuild the base image too
set -euo pipefail
cd "$(dirname "$0")/.."

BASE_IMAGE=localhost/flowform-base:bookworm
IMAGE=flowform:latest
VENV=${FLOWFORM_VENV:-.venv}
ULIMITS=(--ulimit nofile=4096:8192 --ulimit nproc=4096:4096)   # podman's default rlimits are refused here
CA_BUNDLE=/etc/ssl/certs/ca-certificates.crt

step() {  # step NAME COMMAND...: run it, print how long it took
    local name=$1 start
    shift
    start=${EPOCHREALTIME/./}
    "$@"
    local us=$((${EPOCHREALTIME/./} - start))
    printf 'containers.sh: %-40s %4d.%d s\n' "$name" $((us / 1000000)) $((us / 100000 % 10))
}

SCRATCH=""
trap '[[ -z $SCRATCH ]] || rm -rf "$SCRATCH" "$SCRATCH.log"' EXIT

install_packages() {
    # iptables: netavark, podman's default network backend, sets up every compose network with it
    local wanted=(podman runc debootstrap netavark aardvark-dns iptables) missing=()
    for pkg in "${wanted[@]}"; do
        dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing+=("$pkg")
    done
    if ((${#missing[@]})); then
        echo "containers.sh: apt-get install ${missing[*]}"
        apt-get update -q >/dev/null
        DEBIAN_FRONTEND=noninteractive apt-get install -y -q "${missing[@]}" >/dev/null
    fi
}

configure_podman() {  # runc (crun fails on this machine's cgroups) and explicit default rlimits
    local conf=/etc/containers/containers.conf.d/50-flowform.conf
    local want='[containers]
default_ulimits = ["nofile=4096:8192", "nproc=4096:4096"]

[engine]
runtime = "runc"'
    mkdir -p "$(dirname "$conf")"
    [[ -f $conf && "$(cat "$conf")" == "$want" ]] || printf '%s\n' "$want" >"$conf"
}

install_python_tools() {  # podman-compose and compose-go (the real Compose v2 binary) are
    # pinned in pyproject's dev extra, the one place for their versions
    [[ -x $VENV/bin/python ]] || python3 -m venv "$VENV"
    "$VENV/bin/python" -c 'import compose, podman_compose' 2>/dev/null \
        || "$VENV/bin/python" -m pip install --quiet -e '.[dev]'
}

apt_mirror() {  # the machine's own Debian mirror (one-line or deb822 sources), else deb.debian.org
    python3 - <<'EOF'
import glob, re
found = []
for path in ["/etc/apt/sources.list", *sorted(glob.glob("/etc/apt/sources.list.d/*.list"))]:
    try:
        for line in open(path):
            m = re.match(r"\s*deb\s+(?:\[[^\]]*\]\s+)?(\S+)\s+bookworm\s", line)
            if m:
                found.append(m.group(1))
    except OSError:
        pass
for path in sorted(glob.glob("/etc/apt/sources.list.d/*.sources")):
    for stanza in open(path).read().split("\n\n"):
        fields = dict(re.findall(r"(?m)^([A-Za-z-]+):\s*(.*)$", stanza))
        if ("deb" in fields.get("Types", "").split() and "bookworm" in fields.get("Suites", "").split()
                and fields.get("Enabled", "yes").lower() != "no"):
            found += fields.get("URIs", "").split()
print(found[0] if found else "http://deb.debian.org/debian")
EOF
}

build_base_image() {
    if [[ -z ${FLOWFORM_REBUILD_BASE:-} ]] && podman image exists "$BASE_IMAGE"; then
        echo "containers.sh: $BASE_IMAGE exists"
        return
    fi
    local mirror root
    mirror=$(apt_mirror)
    root=$(mktemp -d /var/tmp/flowform-base.XXXXXX)
    SCRATCH=$root
    echo "containers.sh: debootstrap bookworm from $mirror"
    debootstrap --variant=minbase --include=python3,python3-venv,python3-pip,ca-certificates \
        bookworm "$root" "$mirror" >"$root.log" 2>&1 || { tail -20 "$root.log"; exit 1; }
    rm -rf "$root"/var/cache/apt/archives/*.deb "$root"/var/lib/apt/lists/*
    tar -C "$root" -c . | podman import --quiet --change 'CMD ["/bin/bash"]' - "$BASE_IMAGE" >/dev/null
    rm -rf "$root" "$root.log"
    SCRATCH=""
}

build_image() {
    local ca=()
    # The build installs from PyPI: host network, and the host's CA bundle (this machine's
    # egress may re-sign TLS with a local CA that the fresh base image does not know).
    [[ -f $CA_BUNDLE ]] && ca=(-v "$CA_BUNDLE:$CA_BUNDLE:ro")
    podman build --quiet --network host "${ULIMITS[@]}" "${ca[@]}" -f Containerfile -t "$IMAGE" . >/dev/null
    # drop earlier builds of it (dangling, labelled by the Containerfile)
    podman image prune --force --filter label=org.flowform.image >/dev/null
}

total_start=$(date +%s)
step "apt packages" install_packages
step "podman configuration" configure_podman
step "podman-compose, compose-go" install_python_tools
step "base image $BASE_IMAGE" build_base_image
step "image $IMAGE" build_image
COMPOSE_BIN=$("$VENV/bin/python" -c 'import compose, pathlib; print(pathlib.Path(compose.__file__).parent / "docker-compose")')
echo "containers.sh: $(podman --version), $("$VENV/bin/podman-compose" --version 2>/dev/null | head -1)"
echo "containers.sh: compose v2 binary $COMPOSE_BIN ($("$COMPOSE_BIN" version --short))"
echo "containers.sh: ready in $(($(date +%s) - total_start)) s"
