#!/usr/bin/env bash
# What the browser and container tests need, installed where this machine allows it:
# Debian's Chromium for tests/api/test_dashboard_e2e.py (Playwright drives
# /usr/bin/chromium; its own browser download is never used) and podman with a local base
# image for tests/test_compose_stack.py (scripts/podman_setup.sh). Idempotent: installs
# only what is missing. `make test` and `.ci/run` both call it.
#
#   scripts/test_setup.sh           # set up what it can; list what the tests will skip
#   scripts/test_setup.sh --strict  # CI: a part that cannot be set up is an error (exit 1)
#
# (UAVRIS_TEST_SETUP_DRY=1 installs nothing, and CHROMIUM / PODMAN_SETUP name other
# files: for tests/test_setup_script.py.)
set -uo pipefail
cd "$(dirname "$0")/.."

STRICT=0
case ${1:-} in
    --strict) STRICT=1 ;;
    "") ;;
    *) echo "usage: $0 [--strict]" >&2; exit 2 ;;
esac
say() { printf 'test_setup: %s\n' "$*" >&2; }
skipped=()
CHROMIUM=${CHROMIUM:-/usr/bin/chromium}
PODMAN_SETUP=${PODMAN_SETUP:-scripts/podman_setup.sh}
root=0
[[ $(id -u) == 0 && ${UAVRIS_TEST_SETUP_DRY:-0} != 1 ]] && root=1

# --- the browser ---------------------------------------------------------------------
if [[ ! -x $CHROMIUM ]] && ((root)) && command -v apt-get >/dev/null 2>&1; then
    say "installing Debian's chromium (apt-get)"
    { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium; } \
        >/dev/null 2>&1 || say "apt-get install chromium failed"
fi
if [[ ! -x $CHROMIUM ]]; then
    skipped+=("the dashboard tests (tests/api/test_dashboard_e2e.py): no $CHROMIUM; enable with: sudo apt-get install chromium")
fi

# --- podman ---------------------------------------------------------------------------
if ((root)); then
    "$PODMAN_SETUP" >/dev/null
else
    "$PODMAN_SETUP" --check >/dev/null 2>&1
fi
status=$?
if ((status != 0)); then
    skipped+=("the compose-stack tests (tests/test_compose_stack.py): podman is not ready (scripts/podman_setup.sh exit $status); enable with: sudo scripts/podman_setup.sh")
fi

if ((${#skipped[@]})); then
    for s in "${skipped[@]}"; do say "will skip $s"; done
    ((STRICT)) && { say "--strict: the set-up above is required"; exit 1; }
else
    say "browser and podman ready: nothing will be skipped for want of them"
fi
exit 0
