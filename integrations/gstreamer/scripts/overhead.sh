#!/usr/bin/env bash
# What brushflowinterp adds over `brushflow bench` at one pinned level, measured side by side.
# Not a test: the figures depend on the machine and its load (tests never assert wall-clock
# behaviour).
#
#   bash integrations/gstreamer/scripts/overhead.sh [SECONDS] [LEVEL] [ROUNDS]
#                                   (defaults 30, composite-balanced, 2)
#
# Each round runs, one after another on the dev sequence anim_sintel_alley1_clean (640x360)
# looped as a live 30 fps source, 30 -> 60 fps, budget 66 ms, LEVEL pinned:
#   E  the element:  multifilesrc ! pngdec ! videoconvert ! clocksync ! brushflowinterp ! fakesink
#   S  the same pipeline with `identity` in place of the element (what decoding the PNGs costs)
#   B  `brushflow bench --realtime --level LEVEL` (frames decoded before the clock starts)
# and prints each one's CPU seconds (user + sys, /usr/bin/time), the in-betweens' push-to-pull
# latency p50 / p99 (the element's `brushflow-stats`, bench's end-to-end row) and deadline
# misses. The element's added cost per output frame is (E - S - B) CPU seconds / output frames.
set -euo pipefail
cd "$(dirname "$0")/../../.."
secs="${1:-30}"
level="${2:-composite-balanced}"
rounds="${3:-2}"
export GST_PLUGIN_PATH="$PWD/target/release${GST_PLUGIN_PATH:+:$GST_PLUGIN_PATH}"
[ -f target/release/libgstbrushflow.so ] || cargo build --release -p brushflow-gst
[ -x target/release/brushflow ] || cargo build --release --bin brushflow
dev="${BRUSHFLOW_DEV:-../shared/data/dev}/sequences/anim_sintel_alley1_clean"
[ -d "$dev" ] || { echo "skipped: $dev not found (BRUSHFLOW_DEV=folder of the dev data)"; exit 0; }
# shellcheck source=clip.sh
. "$(dirname "$0")/clip.sh"
clip_prepare "$dev"
frames=$((secs * 30))
cpu() { awk '/^cpu /{print $2 + $3}' "$1"; }
faults() { awk '/^cpu /{print $4}' "$1"; }
pipeline() {
  # shellcheck disable=SC2046
  /usr/bin/time -f 'cpu %U %S %R' -o "$loop/time" timeout -s INT $((secs + 60)) gst-launch-1.0 -e -m \
    $(clip_raw_src "$frames") ! "$@" ! fakesink sync=true 2>&1 \
    | grep -o 'brushflow-stats.*' | tail -n 1 || true
}
for r in $(seq 1 "$rounds"); do
  echo "== round $r: $level, $secs s, load $(cut -d' ' -f1-3 /proc/loadavg)"
  st=$(pipeline brushflowinterp budget-ms=66 level="$level")
  e=$(cpu "$loop/time"); ef=$(faults "$loop/time")
  p50=$(grep -o 'latency-p50-ms=(double)[0-9.]*' <<<"$st" | grep -o '[0-9.]*$')
  p99=$(grep -o 'latency-p99-ms=(double)[0-9.]*' <<<"$st" | grep -o '[0-9.]*$')
  miss=$(grep -o 'deadline-misses=(guint64)[0-9]*' <<<"$st" | grep -o '[0-9]*$')
  out=$(grep -o 'frames-out=(guint64)[0-9]*' <<<"$st" | grep -o '[0-9]*$')
  printf 'E element   cpu %6.2f s  p50 %6.2f ms  p99 %6.2f ms  misses %s  outputs %s  minor faults %s\n' "$e" "$p50" "$p99" "$miss" "$out" "$ef"
  pipeline identity >/dev/null
  s=$(cpu "$loop/time")
  printf 'S identity  cpu %6.2f s\n' "$s"
  /usr/bin/time -f 'cpu %U %S %R' -o "$loop/time" target/release/brushflow bench --input "$dev" \
    --realtime --fps-in 30 --factor 2 --budget-ms 66 --duration "$secs" --level "$level" \
    >"$loop/bench" 2>&1
  b=$(cpu "$loop/time"); bf=$(faults "$loop/time")
  read -r bp50 bp99 < <(awk '/^end-to-end/{print $2, $4}' "$loop/bench")
  bmiss=$(grep -o '[0-9]* deadline misses' "$loop/bench" | grep -o '^[0-9]*')
  bout=$(grep -o '[0-9]* frames out' "$loop/bench" | grep -o '^[0-9]*')
  printf 'B bench     cpu %6.2f s  p50 %6.2f ms  p99 %6.2f ms  misses %s  outputs %s  minor faults %s\n' "$b" "$bp50" "$bp99" "$bmiss" "$bout" "$bf"
  awk -v e="$e" -v s="$s" -v b="$b" -v n="$out" -v bn="$bout" 'BEGIN {
    printf "element adds %.2f ms CPU per output frame (E - S: %.2f ms, B: %.2f ms per frame)\n",
      1e3 * ((e - s) / n - b / bn), 1e3 * (e - s) / n, 1e3 * b / bn }'
done
