#!/usr/bin/env bash
# The main job: set everything up, then run the paper's experiment and draw figures 2-4.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
"$here/scripts/setup.sh"
source "$here/scripts/env.sh"
exec "$here/.venv/bin/hogan-paper" "$@"
