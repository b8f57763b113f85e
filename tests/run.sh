#!/usr/bin/env bash
# The whole test suite: Rust unit and end-to-end tests (SQLite always; PostgreSQL too when
# CARINA_TEST_DATABASE_URL is set), then the browser tests in Debian's headless Chromium.
# Installs what it needs first: Chromium and ffmpeg from Debian's packages, playwright-core and the front end's
# tools from npm, rerun-sdk from PyPI.
set -euo pipefail
cd "$(dirname "$0")/.."

chromium="${CHROMIUM:-/usr/bin/chromium}"
CHROMIUM="$chromium" bash scripts/system_packages.sh chromium ffmpeg python3-venv mold
# Two dozen test binaries of a few hundred megabytes each: mold links each in about a second, the system's
# linker in about twenty.
source scripts/fast_linker.sh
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
# What only the test runs need comes from the registries while the test binaries build: rerun-sdk (Rerun's own
# reader, the SDK's version, to verify the recordings the tracking jobs write), moto (a real S3 server for the
# scale-out tests: several servers and workers on one bucket), and the browser tests' playwright-core.
fetched="$(mktemp -d)"
(
  if python3 -m venv tests/.venv >/dev/null 2>&1; then
    if tests/.venv/bin/pip install --quiet --disable-pip-version-check rerun-sdk==0.36.3; then
      tests/.venv/bin/rerun analytics disable >/dev/null 2>&1 || true
      touch "$fetched/rerun"
    fi
    tests/.venv/bin/pip install --quiet --disable-pip-version-check 'moto[server]==5.2.7' && touch "$fetched/moto"
  fi
  (cd tests && npm ci --no-audit --no-fund --loglevel=error) && touch "$fetched/playwright"
) >"$fetched/log" 2>&1 &
fetching=$!
cargo test --workspace --all-targets --no-run
wait "$fetching" || true
cat "$fetched/log" >&2
if [ -e "$fetched/rerun" ]; then
  export RERUN_BIN="$PWD/tests/.venv/bin/rerun"
elif [ -n "${CI:-}" ]; then
  echo "tests/run.sh: cannot install rerun-sdk 0.36.3 from PyPI to verify the recordings" >&2
  exit 1
else
  echo "tests/run.sh: rerun-sdk could not be installed, so the recordings are not verified" >&2
fi
if [ -e "$fetched/moto" ]; then
  export CARINA_TEST_MOTO="$PWD/tests/.venv/bin/moto_server"
elif [ -n "${CI:-}" ]; then
  echo "tests/run.sh: cannot install moto from PyPI for the S3 tests" >&2
  exit 1
else
  echo "tests/run.sh: moto could not be installed, so the S3 tests are skipped" >&2
fi
if [ ! -e "$fetched/playwright" ]; then
  echo "tests/run.sh: cannot install the browser tests' npm packages" >&2
  exit 1
fi

# The test binaries, two at a time (scripts/run_test_binaries.py says why), then the browser tests against the
# binary they built.
python3 scripts/run_test_binaries.py
CARINA_BIN="$PWD/target/debug/carina" CHROMIUM="$chromium" npm --prefix tests test
