#!/usr/bin/env bash
# Set everything up, lint (ruff), then run the whole test suite (cores, node graph, the paper's claims).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
"$here/scripts/setup.sh"
source "$here/scripts/env.sh"
cd "$here"
# Lint first (ruff.toml): the whole repository (git-ignored folders and .venv excluded).
"$here/.venv/bin/ruff" check "$here"
set +e
"$here/.venv/bin/python" -m pytest "$@"
rc=$?
set -e
if [ "$rc" -eq 5 ]; then
  echo "test.sh: pytest collected no tests: that is a failure here" >&2
  exit 1
fi
exit "$rc"
