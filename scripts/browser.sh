#!/usr/bin/env bash
# Install Debian's Chromium and its driver where they are missing: the leaderboard
# page's browser tests (tests/model_zoo/benchmark/test_site_browser.py) drive them,
# and nothing downloads a browser. Needs apt-get (as root, or with sudo).
set -euo pipefail
if [ -x /usr/bin/chromium ] && [ -x /usr/bin/chromedriver ]; then
  exit 0
fi
# shellcheck source=scripts/_apt.sh
. "$(dirname "$0")/_apt.sh"
apt_install scripts/browser.sh "Chromium and chromedriver at /usr/bin/chromium and \
/usr/bin/chromedriver, or the browser tests fail" chromium chromium-driver
