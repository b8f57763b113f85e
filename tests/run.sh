#!/usr/bin/env bash
# The whole test suite: Rust unit and end-to-end tests (SQLite always; PostgreSQL too when
# CARINA_TEST_DATABASE_URL is set), then the browser tests in Debian's headless Chromium.
# Installs what it needs first: Chromium and ffmpeg from Debian's packages, playwright-core and three.js from npm.
set -euo pipefail
cd "$(dirname "$0")/.."

chromium="${CHROMIUM:-/usr/bin/chromium}"
CHROMIUM="$chromium" bash scripts/system_packages.sh chromium ffmpeg
if [ -z "${CARINA_TEST_DATABASE_URL:-}" ]; then
  if [ -n "${CI:-}" ]; then
    echo "tests/run.sh: CI is set but CARINA_TEST_DATABASE_URL is not: CI runs every test on PostgreSQL too" >&2
    exit 1
  fi
  echo "tests/run.sh: CARINA_TEST_DATABASE_URL is not set, so the PostgreSQL runs are skipped" >&2
fi

# The front end, before the binary that embeds it is built: the review page's TypeScript type-checked (tsc) and
# linted (eslint), then bundled by esbuild into static/build/; three.js from npm into static/vendor/ (neither is
# committed).
(cd web && npm ci --no-audit --no-fund --loglevel=error && npm run --silent check && npm run --silent build)
cargo test --workspace --all-targets

(cd tests && npm ci --no-audit --no-fund --loglevel=error)
CARINA_BIN="$PWD/target/debug/carina" CHROMIUM="$chromium" npm --prefix tests test
