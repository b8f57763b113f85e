#!/usr/bin/env bash
# Runs every fuzz target in turn for SECONDS each (default 600), seeded with carina's own writers' output and the
# real samples in ../shared/data. It keeps going past a crash (fork mode) so that every run lasts SECONDS. Crashes land in core/fuzz/artifacts/<target>/; each one found becomes a
# regression test in core/tests/fuzz_regressions.rs.
#
#   cargo install cargo-fuzz   # once
#   bash core/fuzz/run.sh [SECONDS] [TARGET…]
#
# cargo fuzz needs nightly-only compiler flags; RUSTC_BOOTSTRAP=1 lets the machine's stable toolchain take them.
set -euo pipefail
seconds=${1:-600}
shift || true
here=$(cd "$(dirname "$0")" && pwd)
root=$(cd "$here/../.." && pwd)
data=$(cd "$root/../shared/data" 2>/dev/null && pwd || true)
targets=("$@")
[ ${#targets[@]} -gt 0 ] || targets=(nifti metaimage nrrd dicom plus_sequence ndi_csv plain_csv camera_calibration)
corpus="$here/corpus"
(cd "$root" && cargo run -q -p carina-core --example fuzz_seeds -- "$corpus")
if [ -n "$data" ]; then
  cp -n "$data"/ct/single/*.dcm "$corpus/dicom/" || true
  cp -n "$data"/em/plus/*.mha "$corpus/plus_sequence/" || true
  cp -n "$data"/em/ndi/*.csv "$corpus/ndi_csv/" || true
  cp -n "$data"/calib/*.yml "$corpus/camera_calibration/" || true
fi

# Set only now: cargo fingerprints it, and the seed writer above shares the workspace's ordinary build.
export RUSTC_BOOTSTRAP=1
cd "$here/.."
for target in "${targets[@]}"; do
  echo "== $target: ${seconds}s"
  mkdir -p "$here/logs"
  # Short inputs keep thousands of runs a second; a DICOM needs room for a real header and a small image.
  max_len=16384
  [ "$target" = dicom ] && max_len=65536
  cargo fuzz run --fuzz-dir fuzz "$target" "$corpus/$target" -- \
    -max_total_time="$seconds" -max_len="$max_len" -fork=1 -ignore_crashes=1 -ignore_ooms=1 -ignore_timeouts=1 -rss_limit_mb=2048 -timeout=20 -print_final_stats=1 \
    2>&1 | tee "$here/logs/$target.log" | grep -E "^#[0-9]+: cov|INFO: fuzzed for|stat::|SUMMARY|panicked|Test unit written|crash-|oom-" | tail -n 20 || true
done
