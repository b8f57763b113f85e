#!/usr/bin/env bash
# Installs those of Debian's packages named on the command line whose programs are missing: `ffmpeg` (ffmpeg
# and ffprobe, which read and write the videos), `chromium` (the browser tests) and `mold` (a linker that links
# the test binaries in a second where the system's takes twenty). Sourced by the README's two commands, so that a
# fresh machine needs nothing else.
set -euo pipefail

missing=()
for package in "$@"; do
  case "$package" in
    ffmpeg) command -v ffmpeg >/dev/null && command -v ffprobe >/dev/null || missing+=(ffmpeg) ;;
    chromium) [ -x "${CHROMIUM:-/usr/bin/chromium}" ] || missing+=(chromium) ;;
    python3-venv) python3 -c "import ensurepip, venv" 2>/dev/null || missing+=(python3-venv) ;;
    *) command -v "$package" >/dev/null || missing+=("$package") ;;
  esac
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "carina: installing Debian's ${missing[*]}" >&2
  sudo=""
  [ "$(id -u)" -eq 0 ] || sudo="sudo"
  $sudo env DEBIAN_FRONTEND=noninteractive apt-get update -qq
  $sudo env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi
