#!/usr/bin/env bash
# The README's main job as a newcomer runs it (bash scripts/quickstart.sh), on this clone with
# a short training budget: it must finish and print the reference policies' table and the
# trained policy's held-out table. CI runs it on its clean clone, which has no runs/ folder.
set -euo pipefail
cd "$(dirname "$0")/.."
log="$(mktemp)"
trap 'rm -f "$log"' EXIT
bash scripts/quickstart.sh --seconds "${ESSG_QUICKSTART_SECONDS:-20}" 2>&1 | tee "$log"
for want in "held-out scenes:" "held-out evaluation after" "run folder: runs/quickstart-"; do
    grep -q "$want" "$log" || { echo "quickstart-check: the quick start printed no \"$want\"" >&2; exit 1; }
done
echo "quickstart-check: the quick start ran and printed its held-out tables"
