#!/usr/bin/env bash
# Fuzzes carina's HTTP surface (every parser of what a client sends) for SECONDS (default 600), one request per
# input against an in-process server on a temporary SQLite store. It keeps going past a finding (fork mode);
# findings land in server/fuzz/artifacts/http_request/.
#
#   cargo install cargo-fuzz   # once
#   bash server/fuzz/run.sh [SECONDS]
#
# cargo fuzz needs nightly-only compiler flags; RUSTC_BOOTSTRAP=1 lets the machine's stable toolchain take them.
set -euo pipefail
seconds=${1:-600}
here=$(cd "$(dirname "$0")" && pwd)
export RUSTC_BOOTSTRAP=1
mkdir -p "$here/corpus/http_request" "$here/logs"
cd "$here/.."
cargo fuzz run --fuzz-dir fuzz http_request "$here/corpus/http_request" -- \
  -max_total_time="$seconds" -max_len=4096 -fork=1 -ignore_crashes=1 -ignore_timeouts=1 -rss_limit_mb=4096 \
  -timeout=20 -print_final_stats=1 \
  2>&1 | tee "$here/logs/http_request.log" | grep -E "^#[0-9]+: cov|INFO: fuzzed for|stat::|SUMMARY|panicked|Test unit written|crash-" | tail -n 20 || true
