#!/usr/bin/env bash
# Regenerates tests/bad/ (the damaged and awkward inputs that tests/cli/bad_inputs.rs walks, with
# their expectations in tests/bad/cases.tsv) and the fuzz targets' seed corpus in fuzz/corpus/,
# all from fixed seeds (examples/make_bad_inputs.rs).
set -euo pipefail
cd "$(dirname "$0")/.."
cargo run --release --quiet --example make_bad_inputs -- tests/bad --fuzz-seeds fuzz/corpus
