#!/usr/bin/env bash
# Soak of `brushflow live` (issue 22): an hour-long y4m stream on a pipe (the dev sequence
# anim_sintel_alley1_clean, 640x360, looped by ffmpeg and paced at 30 fps with -re) upsampled to
# 60 fps under a 66 ms budget, its resident memory (VmRSS) sampled every 10 s.
#
#   bash tools/soak.sh [SECONDS] [OUTDIR]       (default 3600 s, /tmp/brushflow-soak-DATE)
#
# Writes OUTDIR/rss.tsv (seconds, VmRSS kB), OUTDIR/live.log (live's stderr: its summary at
# the end), OUTDIR/ffmpeg.log and OUTDIR/summary.txt: the first-minute level (the largest
# sample of the first 60 s, when the ladder has calibrated and every buffer exists), the
# largest and smallest samples after it, the last one, the largest deviation from the level
# in percent, and the panics in live's stderr. Exits 0 when every sample after the first
# minute is within SOAK_TOLERANCE_PCT (default 5) of the level and nothing panicked.
# Environment: BRUSHFLOW_BIN (default target/release/brushflow), SOAK_SEQUENCE (a folder of
# %04d.png), SOAK_NICE (default 10). Deadline misses depend on the machine's load and are
# reported in live's summary, not judged here.
set -euo pipefail
secs="${1:-3600}"
out="${2:-/tmp/brushflow-soak-$(date +%Y%m%d-%H%M%S)}"
root="$(cd "$(dirname "$0")/.." && pwd)"
bin="${BRUSHFLOW_BIN:-$root/target/release/brushflow}"
seq="${SOAK_SEQUENCE:-$root/../shared/data/dev/sequences/anim_sintel_alley1_clean}"
tolerance="${SOAK_TOLERANCE_PCT:-5}"
[ -x "$bin" ] || { echo "soak: $bin not built (cargo build --release)" >&2; exit 2; }
[ -f "$seq/0001.png" ] || { echo "soak: no $seq/0001.png (../shared/data/dev)" >&2; exit 2; }
command -v ffmpeg >/dev/null || { echo "soak: ffmpeg not on PATH" >&2; exit 2; }
mkdir -p "$out"
echo "soak: $secs s, output in $out" >&2

ffmpeg -hide_banner -loglevel error -nostdin -re -stream_loop -1 -framerate 30 \
  -i "$seq/%04d.png" -t "$secs" -pix_fmt yuv420p -f yuv4mpegpipe - 2>"$out/ffmpeg.log" |
  nice -n "${SOAK_NICE:-10}" "$bin" live --input - --realtime --output - --factor 2 \
    --budget-ms 66 >/dev/null 2>"$out/live.log" &
pid=$! # nice execs brushflow: this is its pid
echo "$pid" >"$out/pid"
t0=$(date +%s)
: >"$out/rss.tsv"
while kill -0 "$pid" 2>/dev/null; do
  sleep 10
  rss=$(awk '/^VmRSS:/ {print $2}' "/proc/$pid/status" 2>/dev/null || true)
  [ -n "$rss" ] && printf '%s\t%s\n' "$(($(date +%s) - t0))" "$rss" >>"$out/rss.tsv"
  # A live run that outlasts its input by 2 minutes is stopped (Ctrl-C ends it normally).
  if [ $(($(date +%s) - t0)) -gt $((secs + 120)) ]; then kill -INT "$pid" 2>/dev/null || true; fi
done
wait "$pid" && status=0 || status=$?
panics=$(grep -c "panicked" "$out/live.log" || true)
awk -v tol="$tolerance" -v panics="$panics" -v status="$status" '
  { t[NR] = $1; r[NR] = $2 }
  END {
    level = 0; for (i = 1; i <= NR; i++) if (t[i] <= 60 && r[i] > level) level = r[i]
    max = 0; min = -1; dev = 0; n = 0
    for (i = 1; i <= NR; i++) if (t[i] > 60) {
      n++; if (r[i] > max) max = r[i]; if (min < 0 || r[i] < min) min = r[i]
      d = (r[i] - level) * 100 / level; if (d < 0) d = -d; if (d > dev) dev = d
    }
    printf "samples: %d (every 10 s), %d after the first minute\n", NR, n
    printf "first-minute level: %.1f MiB\n", level / 1024
    printf "max after: %.1f MiB, min after: %.1f MiB, last: %.1f MiB (at %d s)\n", max / 1024, min / 1024, r[NR] / 1024, t[NR]
    printf "largest deviation from the level: %.2f%% (tolerance %s%%)\n", dev, tol
    printf "panics: %d, live exit status: %d\n", panics, status
    ok = (n > 0 && dev <= tol && panics == 0 && status == 0)
    printf "soak: %s\n", ok ? "PASS" : "FAIL"
    exit ok ? 0 : 1
  }' "$out/rss.tsv" | tee "$out/summary.txt"
