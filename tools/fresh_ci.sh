#!/usr/bin/env bash
# Rehearses CI as a new machine runs it: a clean clone of main beside a copy of ../shared, an
# empty Python environment first on PATH (no numpy, torch, onnx or pytest), a fresh cargo target
# folder, then `CI=true bash .ci/run`. Prints the wall time of the whole run and of each CI step
# (from .ci/run's own step lines). Run it before each submission.
# Usage: bash tools/fresh_ci.sh [WORKDIR] [BRANCH]   (default: a new folder under /tmp, main)
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
work="${1:-$(mktemp -d /tmp/fresh_ci.XXXXXX)}"
branch="${2:-main}"
shared="$repo/../shared"
[ -d "$shared" ] || { echo "fresh_ci.sh: no ../shared beside $repo to copy" >&2; exit 1; }
mkdir -p "$work"
[ ! -e "$work/brushflow" ] || { echo "fresh_ci.sh: $work/brushflow exists" >&2; exit 1; }

git clone --quiet --branch "$branch" "$repo" "$work/brushflow"
cp -a "$shared" "$work/shared"
# An empty Python: a venv with nothing but pip, first on PATH, so that whatever .ci/run needs
# it must install itself.
python3 -m venv "$work/empty-python"
export PATH="$work/empty-python/bin:$PATH"
export CARGO_TARGET_DIR="$work/brushflow/target"
unset VIRTUAL_ENV PYTHONPATH SCORE_WEIGHTS BRUSHFLOW_MODELS
if python3 -c 'import numpy' 2>/dev/null || python3 -c 'import onnx' 2>/dev/null; then
  echo "fresh_ci.sh: the empty Python is not empty" >&2
  exit 1
fi
echo "fresh_ci.sh: $(git -C "$work/brushflow" log --oneline -1) in $work"
start=$(date +%s)
cd "$work/brushflow"
set +e
CI=true bash .ci/run 2>&1 | tee "$work/ci.log"
rc=${PIPESTATUS[0]}
set -e
end=$(date +%s)
echo "fresh_ci.sh: exit code $rc after $((end - start)) s (log: $work/ci.log)"
echo "fresh_ci.sh: the slowest steps:"
grep '^ci-step ' "$work/ci.log" | sort -k3 -n -r | head -n 3 || true
exit "$rc"
