#!/bin/sh
# The Debian packages zenav needs besides what pip brings from PyPI.  `make sim` and
# `make test` run this first:
#   deploy/system-deps.sh sim    python3 with venv and pip (to build .venv)
#   deploy/system-deps.sh test   the above, and what the tests start: iproute2 (ip netns, the
#                                two-host tests), chromium and chromium-driver (the ground
#                                station's browser test; no browser is downloaded at test time)
# As root (as CI runs) it installs what is missing with apt-get; as anyone else it stops
# at once and prints the one command to run.  Nothing is installed when nothing is missing.
set -eu
PYTHON=${PYTHON:-python3}
need=""
want() { need="$need $1"; }

"$PYTHON" -c 'import ensurepip, venv' 2>/dev/null || want python3-venv
if [ "${1:-sim}" = test ]; then
    command -v ip >/dev/null 2>&1 || want iproute2
    [ -x /usr/bin/chromium ] || want chromium
    [ -x /usr/bin/chromedriver ] || want chromium-driver
fi
[ -z "$need" ] && exit 0

cmd="apt-get install -y --no-install-recommends$need"
if ! command -v apt-get >/dev/null 2>&1; then
    echo "zenav: missing system packages (Debian names):$need; install them with your package manager" >&2
    exit 1
fi
if [ "$(id -u)" -ne 0 ]; then
    echo "zenav: missing system packages:$need" >&2
    echo "run:   sudo apt-get update && sudo $cmd" >&2
    exit 1
fi
echo "zenav: installing system packages:$need"
apt-get update -qq
# shellcheck disable=SC2086
DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $need >/dev/null
