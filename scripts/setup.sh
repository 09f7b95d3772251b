#!/usr/bin/env bash
# One idempotent set-up for a fresh Debian 12 / Python 3.11 machine (root, no GPU).
#   scripts/setup.sh          -> .venv with simcapture + recon and their dependencies
#   SIMCAPTURE_EXTRAS=test    -> also the test-only oracles (optiland, ray, pytest)
# A second run only checks and exits quickly.
set -euo pipefail
here=$(cd "$(dirname "$0")/.." && pwd)
cd "$here"
PY=${PYTHON:-python3}
VENV=${SIMCAPTURE_VENV:-$here/.venv}
extras=${SIMCAPTURE_EXTRAS:-}
hash=$(cat pyproject.toml scripts/setup.sh | sha1sum | cut -c1-12)
stamp="$VENV/.simcapture-setup-$hash-${extras:-base}"

log() { printf '[setup] %s\n' "$*"; }

# 1. libLLVM >= 17 for drjit's LLVM backend (LLVM 15/16 abort with "Cannot select fminimum").
have_llvm() {
  local f
  for f in /usr/lib/*/libLLVM-1[7-9]*.so* /usr/lib/*/libLLVM.so.1[7-9]* /usr/lib/*/libLLVM-2[0-9]*.so* /usr/lib/llvm-*/lib/libLLVM*.so*; do
    [ -e "$f" ] && case "$f" in *LLVM-1[0-6]*|*llvm-1[0-6]/*) ;; *) return 0 ;; esac
  done
  return 1
}
if ! have_llvm; then
  if command -v apt-get >/dev/null && [ "$(id -u)" = 0 ]; then
    log "installing libllvm19 (drjit's LLVM backend needs LLVM >= 17)"
    apt-get update -qq || log "apt-get update failed; trying install anyway"
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libllvm19 >/dev/null \
      || log "WARNING: could not install libllvm19: LLVM variants will not work; rendering falls back to the slower scalar variants (run 'python -m simcapture doctor')"
  else
    log "WARNING: no libLLVM >= 17 and no root apt-get: install libllvm19 yourself, or rendering uses scalar variants"
  fi
fi

# the test environment is a superset of the base one
# 2. the test suite drives the reconstruction viewer page in headless Chromium (Debian's package).
if [ "$extras" = test ] && ! command -v chromium >/dev/null; then
  if command -v apt-get >/dev/null && [ "$(id -u)" = 0 ]; then
    log "installing chromium (viewer page test)"
    { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; } \
      || log "WARNING: could not install chromium: the viewer browser test will be skipped"
  else
    log "WARNING: chromium missing and no root apt-get: the viewer browser test will be skipped"
  fi
fi

if [ -f "$stamp" ] || { [ -z "$extras" ] && [ -f "$VENV/.simcapture-setup-$hash-test" ]; }; then
  log "environment up to date ($VENV)"; exit 0
fi

# 3. venv; torch==2.13.0 FIRST (the CPU build on local disk) so no dependency pulls a CUDA torch.
[ -x "$VENV/bin/python" ] || "$PY" -m venv "$VENV"
pip() { "$VENV/bin/python" -m pip "$@"; }
pip install -q --upgrade pip >/dev/null
"$VENV/bin/python" -c "import torch, sys; sys.exit(torch.__version__.split('+')[0] != '2.13.0')" 2>/dev/null \
  || { log "installing torch==2.13.0 (CPU build)"; pip install -q torch==2.13.0; }
if [ -n "$extras" ]; then spec=".[${extras}]"; else spec="."; fi
log "installing simcapture $spec"
pip install -q -e "$spec"
rm -f "$VENV"/.simcapture-setup-*
touch "$stamp"
log "done: $VENV"
