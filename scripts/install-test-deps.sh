#!/usr/bin/env bash
# Installs what the test suite needs besides the Rust toolchain: headless Chromium, used by the
# viewer's browser test (tests/viewer_browser.rs) and bench (benches/viewer.rs). Debian or
# Ubuntu (the `chromium` package); run as root or with sudo. Does nothing when a Chromium is
# already there (PARASDM_CHROMIUM, or chromium / chromium-browser / google-chrome on PATH).
set -euo pipefail

if [[ -n "${PARASDM_CHROMIUM:-}" && -x "${PARASDM_CHROMIUM}" ]]; then
  echo "Chromium: ${PARASDM_CHROMIUM}"
  exit 0
fi
for name in chromium chromium-browser google-chrome google-chrome-stable; do
  if command -v "$name" >/dev/null 2>&1; then
    echo "Chromium: $(command -v "$name")"
    exit 0
  fi
done

if ! command -v apt-get >/dev/null 2>&1; then
  echo "error: no apt-get here; install Chromium yourself and set PARASDM_CHROMIUM to its path" >&2
  exit 1
fi
sudo=""
if [[ "$(id -u)" -ne 0 ]]; then
  sudo="sudo"
fi
export DEBIAN_FRONTEND=noninteractive
$sudo apt-get update -qq
$sudo apt-get install -y -qq chromium
echo "Chromium: $(command -v chromium)"
