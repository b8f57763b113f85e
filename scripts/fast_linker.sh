# Sourced by tests/run.sh and .ci/run: link with mold where it is installed (scripts/system_packages.sh installs
# it), else with the system's linker. The same flags for clippy and the tests, so neither rebuilds the other's
# build scripts.
if command -v mold >/dev/null 2>&1 && [ -z "${CARGO_TARGET_X86_64_UNKNOWN_LINUX_GNU_RUSTFLAGS:-}" ] \
  && [ "$(uname -m)" = "x86_64" ]; then
  export CARGO_TARGET_X86_64_UNKNOWN_LINUX_GNU_RUSTFLAGS="-C link-arg=-fuse-ld=mold"
fi
