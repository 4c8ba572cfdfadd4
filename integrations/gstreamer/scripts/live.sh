#!/usr/bin/env bash
# brushflowinterp live, with its statistics printed. Not a test: what it prints depends on the
# machine's speed and load (tests never assert wall-clock behaviour).
#
#   bash integrations/gstreamer/scripts/live.sh [SECONDS]      (default 60)
#
# 1. `videotestsrc is-live=true ! brushflowinterp budget-ms=66 ! fakesink sync=true` for 10 s;
# 2. the dev sequence anim_sintel_alley1_clean (640x360) looped back and forth as a live 30 fps
#    source of raw RGB frames (decoded once before; LIVE_PNG=1 adds a run with pngdec in the
#    pipeline), 30 -> 60 fps, budget-ms=66, for SECONDS, then `brushflow bench` on the same
#    clip and settings right after (side by side: same machine, same minute).
# Each run's totals are the element message `brushflow-stats` that the element posts at EOS.
set -euo pipefail
cd "$(dirname "$0")/../../.."
secs="${1:-60}"
export GST_PLUGIN_PATH="$PWD/target/release${GST_PLUGIN_PATH:+:$GST_PLUGIN_PATH}"
[ -f target/release/libgstbrushflow.so ] || cargo build --release -p brushflow-gst
dev="${BRUSHFLOW_DEV:-../shared/data/dev}/sequences/anim_sintel_alley1_clean"

stats() { grep -o 'brushflow-stats.*' | tail -n 1; }
echo "== videotestsrc, 10 s"; uptime
timeout -s INT 30 gst-launch-1.0 -e -m videotestsrc is-live=true num-buffers=300 \
  ! video/x-raw,format=I420,width=640,height=360,framerate=30/1 \
  ! brushflowinterp budget-ms=66 ! fakesink sync=true 2>&1 | stats

if [ ! -d "$dev" ]; then
  echo "skipped the dev sequence: $dev not found (BRUSHFLOW_DEV=folder of the dev data)"
  exit 0
fi
# shellcheck source=clip.sh
. "$(dirname "$0")/clip.sh"
clip_prepare "$dev"
frames=$((secs * 30))
echo "== $dev live (raw RGB ${w}x${h} frames), $secs s, 30 -> 60 fps, budget 66 ms"; uptime
# shellcheck disable=SC2046
timeout -s INT $((secs + 60)) gst-launch-1.0 -e -m $(clip_raw_src "$frames") \
  ! brushflowinterp budget-ms=66 ! fakesink sync=true 2>&1 | stats
if [ -n "${LIVE_PNG:-}" ]; then
  echo "== the same with pngdec in the pipeline (decoding shares the cores)"; uptime
  timeout -s INT $((secs + 60)) gst-launch-1.0 -e -m multifilesrc location="$loop/%04d.png" index=1 \
    loop=true num-buffers="$frames" caps=image/png,framerate=30/1 ! pngdec ! videoconvert \
    ! video/x-raw,format=RGB ! clocksync ! brushflowinterp budget-ms=66 ! fakesink sync=true 2>&1 | stats
fi
echo "== brushflow bench, same clip and settings"; uptime
[ -x target/release/brushflow ] || cargo build --release --bin brushflow
target/release/brushflow bench --input "$dev" --realtime --fps-in 30 --factor 2 --budget-ms 66 \
  --duration "$secs"
