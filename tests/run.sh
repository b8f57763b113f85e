#!/usr/bin/env bash
# The whole test suite: Rust unit and end-to-end tests (SQLite always; PostgreSQL too when
# CARINA_TEST_DATABASE_URL is set), then the browser tests in Debian's headless Chromium.
set -euo pipefail
cd "$(dirname "$0")/.."

cargo test --workspace --all-targets

if ! command -v node >/dev/null || [ ! -x "${CHROMIUM:-/usr/bin/chromium}" ]; then
  echo "tests/run.sh: the browser tests need Node.js and Chromium (apt-get install chromium); .ci/run installs them" >&2
  exit 1
fi
(cd tests && npm ci --no-audit --no-fund --loglevel=error)
CARINA_BIN="$PWD/target/debug/carina" npm --prefix tests test
