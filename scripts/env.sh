# Sourced by the project's scripts: the fixed locations of the build cache and libtorch.
# Override ESSG_CACHE_DIR or CARGO_TARGET_DIR to move them.
ESSG_CACHE_DIR="${ESSG_CACHE_DIR:-${XDG_CACHE_HOME:-$HOME/.cache}/essg}"
export ESSG_CACHE_DIR
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$ESSG_CACHE_DIR/target}"
eval "$(bash "$(dirname "${BASH_SOURCE[0]}")/setup.sh" --print-env)"
