#!/usr/bin/env bash
# Installs what essg needs on a fresh machine, idempotently:
#   - libtorch 2.11.0 (for tch 0.24.0) from the PyTorch wheel on PyPI, CPU part only,
#     into a fixed folder outside the clone so that it survives between runs;
#   - the Debian packages the build needs (C and C++ compilers for lmdb-master-sys and torch-sys).
# Prints the environment to export (LIBTORCH, LD_LIBRARY_PATH) as `export` lines
# when called as `scripts/setup.sh --print-env`; source scripts/env.sh to get them.
set -euo pipefail

ESSG_CACHE_DIR="${ESSG_CACHE_DIR:-${XDG_CACHE_HOME:-$HOME/.cache}/essg}"
TORCH_VERSION="2.11.0"
# The CPU library of the torch 2.11.0 wheel links against these two CUDA 13.0 runtime
# wheels (named by the wheel's cuda-toolkit==13.0.2 requirement, extras cudart and cupti).
CUDA_RUNTIME_WHEELS=("nvidia-cuda-runtime==13.0.96.*" "nvidia-cuda-cupti==13.0.85.*")
LIBTORCH_PARENT="$ESSG_CACHE_DIR/libtorch-$TORCH_VERSION"
LIBTORCH="$LIBTORCH_PARENT/torch"

log() { printf '[setup] %s\n' "$*" >&2; }

install_apt() {
    local missing=()
    command -v cc >/dev/null 2>&1 || missing+=(gcc)
    command -v c++ >/dev/null 2>&1 || missing+=(g++)
    # The distributed tests: network namespaces with veth links (ip), throwaway TLS
    # certificates (openssl, scripts/make-certs.sh).
    command -v ip >/dev/null 2>&1 || missing+=(iproute2)
    command -v openssl >/dev/null 2>&1 || missing+=(openssl)
    if [ "${#missing[@]}" -gt 0 ]; then
        log "installing Debian packages: ${missing[*]}"
        apt-get update -qq
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}"
    fi
}

install_libtorch() {
    if [ -f "$LIBTORCH/lib/libtorch_cpu.so" ]; then
        log "libtorch $TORCH_VERSION already at $LIBTORCH"
        return
    fi
    command -v python3 >/dev/null 2>&1 || { log "python3 with pip is needed to fetch libtorch"; exit 1; }
    local tmp="$LIBTORCH_PARENT.partial"
    rm -rf "$tmp"
    mkdir -p "$tmp"
    log "installing libtorch $TORCH_VERSION (CPU part of the PyPI wheel, about 540 MB) into $LIBTORCH_PARENT"
    python3 -m pip install --quiet --no-deps --no-compile --target "$tmp" \
        "torch==$TORCH_VERSION" "${CUDA_RUNTIME_WHEELS[@]}"
    # Make the CUDA runtime libraries findable next to libtorch's own.
    find "$tmp/nvidia" -name '*.so*' -path '*/lib/*' -exec ln -sf {} "$tmp/torch/lib/" \; 2>/dev/null || true
    [ -f "$tmp/torch/lib/libtorch_cpu.so" ] || { log "libtorch_cpu.so missing after install"; exit 1; }
    rm -rf "$LIBTORCH_PARENT"
    mv "$tmp" "$LIBTORCH_PARENT"
    # The symlinks pointed into the partial folder: redo them in place.
    find "$LIBTORCH_PARENT/nvidia" -name '*.so*' -path '*/lib/*' -exec ln -sf {} "$LIBTORCH/lib/" \; 2>/dev/null || true
    log "libtorch ready at $LIBTORCH"
}

case "${1:-}" in
    --print-env)
        echo "export LIBTORCH=\"$LIBTORCH\""
        echo "export LD_LIBRARY_PATH=\"$LIBTORCH/lib\${LD_LIBRARY_PATH:+:\$LD_LIBRARY_PATH}\""
        ;;
    ""|--install)
        install_apt
        install_libtorch
        ;;
    *)
        echo "usage: scripts/setup.sh [--install|--print-env]" >&2
        exit 2
        ;;
esac
