#!/usr/bin/env bash
# What tests/test_compose_stack.py needs on a Debian 12 machine with no Docker engine and no
# image registry: podman (with runc), a podman configuration that works here, and a local
# stand-in for python:3.11-slim built from Debian packages. Idempotent: each step checks
# first and does nothing when already done; the base image is reused while its inputs
# (below) are unchanged. Needs root for apt-get and /etc/containers. docs/docker.md.
#
#   scripts/podman_setup.sh          # set up; prints the base image's name on its last line
#   scripts/podman_setup.sh --check  # change nothing; the name if all is ready, else exit 3
#
# Exit status: 0 ready; 3 not ready and cannot be made so here (not root, or podman cannot
# run a container on this machine), or not ready with --check; 1 a step failed.
set -euo pipefail

CHECK=0
case ${1:-} in
    --check) CHECK=1 ;;
    "") ;;
    *) echo "usage: $0 [--check]" >&2; exit 2 ;;
esac

SUITE=bookworm  # Python 3.11, like python:3.11-slim (and the cp311 torch wheel)
PACKAGES=python3,python3-venv,ca-certificates,passwd
CONF=/etc/containers/containers.conf.d/uavris-twin.conf

say() { printf 'podman_setup: %s\n' "$*" >&2; }
die() { say "ERROR: $*"; exit 1; }
cannot() { say "$*"; exit 3; }
# A step that changes the machine: refused with --check, and needs root.
may_change() {
    ((CHECK == 0)) || cannot "not ready: $1 (scripts/podman_setup.sh does it)"
    [[ $(id -u) == 0 ]] || cannot "not ready: $1, which needs root"
}

# --- packages ---------------------------------------------------------------------------
missing=()
for tool in podman runc debootstrap; do
    command -v "$tool" >/dev/null 2>&1 || missing+=("$tool")
done
if ((${#missing[@]})); then
    may_change "install ${missing[*]} (apt-get)"
    say "installing ${missing[*]} (apt-get)"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq >/dev/null || die "apt-get update failed"
    apt-get install -y -qq "${missing[@]}" >/dev/null || die "apt-get install ${missing[*]} failed"
fi

# --- podman configuration ---------------------------------------------------------------
# runc: crun (podman's default when installed) refuses this machine's cgroup layout
# ("cgroups in hybrid mode not supported"). No default ulimits: setting RLIMIT_NOFILE in
# a container is not permitted here, and podman sets it by default.
want_conf=$'[containers]\ndefault_ulimits = []\n\n[engine]\nruntime = "runc"'
if [[ ! -f $CONF || $(cat "$CONF") != "$want_conf" ]]; then
    may_change "write $CONF"
    mkdir -p "$(dirname "$CONF")"
    printf '%s\n' "$want_conf" >"$CONF"
    say "wrote $CONF"
fi

# --- base image -------------------------------------------------------------------------
# What python:3.11-slim gives a Dockerfile: `python` and `pip` on the PATH, installing where
# no EXTERNALLY-MANAGED marker stops them (a venv in /opt/venv), Debian's useradd; no apt
# lists, downloaded packages, docs or translations. pip trusts the system's certificates,
# as the host's /etc/pip.conf makes it do: a build that must trust this machine's (a TLS
# proxy's CA) mounts the host's bundle there, so the image itself does not carry it.
build_base() {  # ROOTFS_DIR IMAGE MIRROR
    debootstrap --variant=minbase --include="$PACKAGES" "$SUITE" "$1" "$3" >"$1.log" 2>&1 \
        || { tail -20 "$1.log" >&2; die "debootstrap failed"; }
    rm -f "$1.log"
    chroot "$1" python3 -m venv /opt/venv
    rm -rf "$1"/var/cache/apt/archives/*.deb "$1"/var/lib/apt/lists/* \
           "$1"/usr/share/doc/* "$1"/usr/share/man/* "$1"/usr/share/locale/*
    tar -C "$1" -c . | podman import -q \
        --change 'ENV PATH=/opt/venv/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
        --change 'ENV LANG=C.UTF-8' \
        --change 'ENV PIP_CERT=/etc/ssl/certs/ca-certificates.crt' \
        --change 'CMD ["python3"]' \
        - "$2" >/dev/null || die "podman import failed"
}

# The Debian archive apt already uses (the script names no host of its own); apt knows a
# source's label only once its lists are there.
debian_archive() {
    apt-get indextargets --format '$(LABEL) $(RELEASE) $(REPO_URI)' 'Identifier: Packages' \
        2>/dev/null | awk '$1 == "Debian" && $2 !~ /-/ {print $3; exit}'
}
mirror=$(debian_archive)
if [[ -z $mirror && $CHECK == 0 && $(id -u) == 0 ]]; then
    apt-get update -qq >/dev/null || die "apt-get update failed"
    mirror=$(debian_archive)
fi
[[ -n $mirror ]] || die "no Debian archive in apt's sources (after apt-get update, as root)"
# The image's name carries a digest of all that makes it (bash prints the function without
# its comments): a change to any of it builds a new base, and with it new images.
key=$(printf '%s\n' "$SUITE" "$PACKAGES" "$mirror" "$(declare -f build_base)" \
      | sha256sum | cut -c1-12)
BASE_IMAGE=localhost/uavris-twin-base:$SUITE-$key

if podman image exists "$BASE_IMAGE"; then
    say "base image $BASE_IMAGE: reused"
else
    may_change "build the base image $BASE_IMAGE"
    rootfs=$(mktemp -d /var/tmp/uavris-base.XXXXXX)
    trap 'rm -rf "$rootfs" "$rootfs.log"' EXIT
    say "building $BASE_IMAGE (debootstrap $SUITE from $mirror)"
    build_base "$rootfs" "$BASE_IMAGE" "$mirror"
    say "built $BASE_IMAGE"
    # Older base images go when no image is built on them any more (else podman keeps them).
    podman images --format '{{.Repository}}:{{.Tag}}' localhost/uavris-twin-base \
        | grep -vxF "$BASE_IMAGE" | xargs -r podman rmi >/dev/null 2>&1 || true
fi

# --- smoke check ------------------------------------------------------------------------
out=$(podman run --rm --network none "$BASE_IMAGE" \
      python -c 'import sys; print(sys.version_info[:2])' 2>&1) \
    || cannot "podman cannot run a container here: $out"
[[ $out == "(3, 11)" ]] || die "$BASE_IMAGE runs Python $out, not 3.11"
echo "$BASE_IMAGE"
