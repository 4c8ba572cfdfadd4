#!/usr/bin/env bash
# Coverage-guided fuzzing of one parser of untrusted bytes, on stable Rust:
#   bash tools/fuzz.sh TARGET SECONDS        (TARGET: y4m, images, flo, cli; see fuzz/fuzz_targets/)
# cargo fuzz (libFuzzer) with `--sanitizer none`: cargo-fuzz passes only stable `-C` flags to
# rustc then (sancov instrumentation, debug assertions and overflow checks); the sanitizers are
# what needs nightly (`-Zsanitizer`). Rust code is memory-safe without them: a panic or an abort
# is the finding. cargo-fuzz is installed with `cargo install cargo-fuzz` when missing (needs a
# C++ compiler for libFuzzer). Not part of CI: fuzzing is a tool; what it finds becomes a plain
# test (tests/api/fuzz_regressions.rs).
#
# The committed seeds are fuzz/corpus/TARGET (tools/make_bad_inputs.sh writes them); the corpus
# the run grows is fuzz/work/TARGET and findings land in fuzz/artifacts/TARGET (both ignored by
# git). The last lines are libFuzzer's final statistics (stat::number_of_executed_units = execs).
# FUZZ_NICE (default 15) is the niceness; extra arguments after SECONDS go to libFuzzer.
set -euo pipefail
target="${1:?usage: tools/fuzz.sh TARGET SECONDS [libFuzzer args] (TARGET: y4m images flo cli)}"
seconds="${2:?usage: tools/fuzz.sh TARGET SECONDS}"
shift 2
cd "$(dirname "$0")/../fuzz"
case "$target" in y4m | images | flo | cli) ;; *)
  echo "unknown fuzz target $target (expected y4m, images, flo or cli)" >&2
  exit 2
  ;;
esac
if ! cargo fuzz --version >/dev/null 2>&1; then
  echo "cargo-fuzz not found: installing it (cargo install cargo-fuzz --locked)" >&2
  cargo install cargo-fuzz --locked
fi
mkdir -p "work/$target" "artifacts/$target" "corpus/$target"
# A 4 GiB address space per run (-rss_limit_mb, malloc counted by libFuzzer's RSS thread), 10 s
# per input: a header that makes the reader allocate or loop beyond that is a finding too.
exec nice -n "${FUZZ_NICE:-15}" cargo fuzz run --sanitizer none "$target" \
  "work/$target" "corpus/$target" -- \
  -max_total_time="$seconds" -print_final_stats=1 -rss_limit_mb=4096 -timeout=10 \
  -artifact_prefix="artifacts/$target/" "$@"
