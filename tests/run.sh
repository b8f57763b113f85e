#!/usr/bin/env bash
# The whole test suite: Rust unit and end-to-end tests (SQLite always; PostgreSQL too when
# CARINA_TEST_DATABASE_URL is set), then the browser tests in Debian's headless Chromium.
# Installs what it needs first: Chromium and ffmpeg from Debian's packages, playwright-core and three.js from npm.
set -euo pipefail
cd "$(dirname "$0")/.."

chromium="${CHROMIUM:-/usr/bin/chromium}"
missing=()
[ -x "$chromium" ] || missing+=(chromium)
command -v ffmpeg >/dev/null && command -v ffprobe >/dev/null || missing+=(ffmpeg)
if [ ${#missing[@]} -gt 0 ]; then
  echo "tests/run.sh: installing Debian's ${missing[*]} for the tests" >&2
  sudo=""
  [ "$(id -u)" -eq 0 ] || sudo="sudo"
  $sudo env DEBIAN_FRONTEND=noninteractive apt-get update -qq
  $sudo env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi
if [ -z "${CARINA_TEST_DATABASE_URL:-}" ]; then
  echo "tests/run.sh: CARINA_TEST_DATABASE_URL is not set, so the PostgreSQL runs are skipped" >&2
fi

cargo test --workspace --all-targets

(cd tests && npm ci --no-audit --no-fund --loglevel=error)
# three.js for the 3-D airway view, from npm into static/vendor/ (not committed).
(cd web && npm ci --no-audit --no-fund --loglevel=error && npm run --silent build)
CARINA_BIN="$PWD/target/debug/carina" CHROMIUM="$chromium" npm --prefix tests test
