# Sourced by live.sh and overhead.sh: the dev clip as the loop `brushflow bench` plays
# (1 2 .. 10 9 .. 2: no jump back to the start), as PNG links and as raw RGB frames decoded
# once (a camera delivers raw frames, and `bench` decodes before its clock starts too, so PNG
# decoding need not share the two cores with the element).
#   clip_prepare DEV_SEQUENCE_DIR    sets $loop (a temporary folder, removed at exit), $w, $h
#   clip_raw_src FRAMES              the gst-launch source of the raw loop, live at 30 fps
clip_prepare() {
  loop=$(mktemp -d)
  trap 'rm -rf "$loop"' EXIT
  local n=0 i f
  for i in $(seq 1 10) $(seq 9 -1 2); do
    n=$((n + 1))
    ln -s "$(realpath "$1")/$(printf %04d "$i").png" "$loop/$(printf %04d "$n").png"
  done
  # The size from the PNG header (IHDR: width, height as big-endian 32-bit at bytes 16, 20).
  be32() { od -An -tu1 -j"$2" -N4 "$1" | awk '{print $1 * 16777216 + $2 * 65536 + $3 * 256 + $4}'; }
  w=$(be32 "$loop/0001.png" 16)
  h=$(be32 "$loop/0001.png" 20)
  for f in "$loop"/*.png; do
    gst-launch-1.0 -q filesrc location="$f" ! pngdec ! videoconvert ! video/x-raw,format=RGB \
      ! filesink location="${f%.png}.rgb"
  done
}
clip_raw_src() {
  echo "multifilesrc location=$loop/%04d.rgb index=1 loop=true num-buffers=$1 ! rawvideoparse" \
    "format=rgb width=$w height=$h framerate=30/1 ! clocksync"
}
