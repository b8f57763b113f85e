#!/usr/bin/env bash
# The README's first command: installs what the demo needs and is missing (Debian's ffmpeg; from npm, three.js
# into static/vendor/ and the review page bundled into static/build/), builds carina and runs `carina demo`,
# which prints the URL to open. Extra arguments go to `carina demo` (say, --bind 127.0.0.1:9000).
set -euo pipefail
cd "$(dirname "$0")/.."

bash scripts/system_packages.sh ffmpeg
(cd web && npm ci --no-audit --no-fund --loglevel=error && npm run --silent build)
exec cargo run --release --bin carina -- demo "$@"
