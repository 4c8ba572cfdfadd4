#!/usr/bin/env bash
# Byte-identical check of a brushflow binary against a recorded baseline.
#
#   tools/arch_identical.sh record BIN DIR   run BIN, keep its outputs under DIR
#   tools/arch_identical.sh check  BIN DIR   run BIN again, diff against DIR (exit 1 on a change)
#
# It runs the bundled `interp` demo (sha256 of every output file) and `brushflow eval` on the dev
# triplets for composite at fast / balanced, for `--method learned`, and `--sequences`
# (the JSON with timing fields removed, and the sha256 of every saved prediction).
set -euo pipefail
mode=${1:?record|check}
bin=$(realpath "${2:?binary}")
base=${3:?baseline dir}
# Both binaries read the same networks (their compiled-in default folders differ).
export BRUSHFLOW_MODELS=${BRUSHFLOW_MODELS:-$(cd "$(dirname "$0")/.." && pwd)/models}
dev=${BRUSHFLOW_DEV:-$(cd "$(dirname "$0")/../.." && pwd)/shared/data/dev}
[ -d "$dev/triplets" ] || dev=/work/shared/data/dev
case $mode in
record) out=$base ;;
check) out=$(mktemp -d) ;;
*) echo "usage: $0 record|check BIN DIR" >&2; exit 2 ;;
esac
mkdir -p "$out"

strip_timing() { # JSON on stdin, timing fields removed, keys sorted
	python3 -c '
import json, sys
def strip(v):
    if isinstance(v, dict):
        return {k: strip(x) for k, x in v.items() if not (k.endswith("_ms") or k.endswith("_s") or k in ("elapsed", "wall", "seconds"))}
    if isinstance(v, list):
        return [strip(x) for x in v]
    return v
json.dump(strip(json.load(sys.stdin)), sys.stdout, indent=1, sort_keys=True)
print()'
}
hashes() { (cd "$1" && find . -type f | LC_ALL=C sort | xargs -r sha256sum); }

work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
"$bin" interp --quiet --output "$work/demo" --backend cpu
hashes "$work/demo" >"$out/interp-demo.sha256"

run_eval() { # name, args...
	local name=$1
	shift
	"$bin" eval --quiet --backend cpu --json "$work/$name.json" --save-pred "$work/$name-pred" "$@"
	strip_timing <"$work/$name.json" >"$out/eval-$name.json"
	hashes "$work/$name-pred" >"$out/eval-$name-pred.sha256"
}
run_eval fast --triplets "$dev/triplets" --method composite --quality fast
run_eval balanced --triplets "$dev/triplets" --method composite --quality balanced
run_eval learned --triplets "$dev/triplets" --method learned
run_eval sequences --sequences "$dev/sequences" --method composite

if [ "$mode" = check ]; then
	if diff -r "$base" "$out"; then
		echo "identical: $(ls "$out" | wc -l) files match $base"
		rm -rf "$out"
	else
		echo "DIFFERENT (new outputs kept in $out)" >&2
		exit 1
	fi
else
	echo "recorded $(ls "$out" | wc -l) files in $out"
fi
