#!/usr/bin/env bash
# Debian 12 packages the cell needs: Python venv and headers, espeak-ng (voices for
# synthesized instructions), sox, libsndfile (soundfile), PortAudio (microphone), ffmpeg.
set -euo pipefail
PKGS=(python3 python3-venv python3-dev build-essential git espeak-ng sox libsndfile1
      libportaudio2 ffmpeg)
missing=()
for p in "${PKGS[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${missing[@]}"
fi
