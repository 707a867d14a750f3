#!/usr/bin/env bash
# Screenshots a recording as the rerun viewer shows it: the viewer (the `rerun` on PATH,
# `pip install rerun-sdk==0.36.3`) runs on FILE.rrd in a virtual X display of its own
# (Xvfb, software Vulkan), the whole screen is saved as OUT.png after WAIT_SECONDS
# (default 10) and everything is stopped again, also on failure.
#
#   scripts/screenshot.sh FILE.rrd WIDTHxHEIGHT OUT.png [WAIT_SECONDS] [CLICK ...]
#
# Each CLICK, done in order after the wait with 3 s between them, is `X,Y`: a left click
# at that pixel (a tab, or a bench's training recording in the Sources panel). The
# pointer then leaves the picture's views (no hover tooltips).
# E.g. scripts/screenshot.sh results/ant-goal/recording.rrd 1920x1080 /tmp/ant.png 10 600,41
#
# The viewer gets an empty HOME (no saved layout or state of an earlier viewer is
# reused) and a free gRPC port (the file is never handed to a viewer already running,
# and no SDK finds this one). Installs xvfb, mesa-vulkan-drivers, imagemagick and
# xdotool when missing (Debian). The viewer auto-plays the timeline: the step shown
# depends on the wait.
set -euo pipefail

usage="usage: $0 FILE.rrd WIDTHxHEIGHT OUT.png [WAIT_SECONDS] [X,Y ...]"
if (($# < 3)); then
  echo "$usage" >&2
  exit 2
fi
file=$1 size=$2 out=$3
wait_s=${4:-10}
clicks=("${@:5}")
[[ -f $file ]] || { echo "error: $file: no such file" >&2; exit 2; }
[[ $size =~ ^([0-9]+)x([0-9]+)$ ]] || { echo "error: size must be WIDTHxHEIGHT, e.g. 1920x1080" >&2; exit 2; }
width=${BASH_REMATCH[1]} height=${BASH_REMATCH[2]}
[[ $wait_s =~ ^[0-9]+([.][0-9]+)?$ ]] || { echo "error: WAIT_SECONDS must be a number" >&2; exit 2; }
for point in "${clicks[@]}"; do
  [[ $point =~ ^[0-9]+,[0-9]+$ ]] || { echo "error: a click is X,Y, not '$point'" >&2; exit 2; }
done
file=$(realpath "$file")
out=$(realpath -m "$out")
mkdir -p "$(dirname "$out")"
command -v rerun >/dev/null 2>&1 || { echo "error: no rerun viewer on PATH: pip install rerun-sdk==0.36.3" >&2; exit 1; }

# shellcheck source=scripts/install-missing.sh
source "$(dirname "${BASH_SOURCE[0]}")/install-missing.sh"
install_missing xvfb mesa-vulkan-drivers libvulkan1 imagemagick xdotool

work=$(mktemp -d)
xvfb_pid="" viewer_pid=""
cleanup() {
  if [[ -n $viewer_pid ]]; then kill -- "-$viewer_pid" 2>/dev/null || kill "$viewer_pid" 2>/dev/null || true; fi
  if [[ -n $xvfb_pid ]]; then kill "$xvfb_pid" 2>/dev/null || true; fi
  wait 2>/dev/null || true
  rm -rf "$work"
}
trap cleanup EXIT

# A display of its own: Xvfb picks a free number and writes it to the pipe.
exec {display_fd}<> <(:)
Xvfb -displayfd "$display_fd" -screen 0 "${width}x${height}x24" -extension Composite -nolisten tcp \
  >"$work/xvfb.log" 2>&1 &
xvfb_pid=$!
read -r -t 30 number <&"$display_fd" || { echo "error: Xvfb did not start:" >&2; cat "$work/xvfb.log" >&2; exit 1; }
export DISPLAY=":$number"

# A free port for the viewer's gRPC server.
port=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')

mkdir -m 700 "$work/home" "$work/runtime"
start=$SECONDS
HOME="$work/home" XDG_CONFIG_HOME="$work/home/.config" XDG_DATA_HOME="$work/home/.local/share" \
  XDG_CACHE_HOME="$work/home/.cache" XDG_RUNTIME_DIR="$work/runtime" \
  setsid rerun --port "$port" --bind 127.0.0.1 --hide-welcome-screen \
  --window-size "${width}x${height}" "$file" >"$work/viewer.log" 2>&1 </dev/null &
viewer_pid=$!

# The window, placed over the whole screen (there is no window manager to maximise it).
window=""
for _ in $(seq 1 120); do
  window=$(xdotool search --onlyvisible --name . 2>/dev/null | head -n 1 || true)
  [[ -n $window ]] && break
  if ! kill -0 "$viewer_pid" 2>/dev/null; then break; fi
  sleep 0.5
done
if [[ -z $window ]]; then
  echo "error: the viewer opened no window:" >&2
  tail -n 30 "$work/viewer.log" >&2
  exit 1
fi
xdotool windowmove "$window" 0 0 windowsize "$window" "$width" "$height" 2>/dev/null || true
# The pointer starts in the middle of the screen, over a view: on the title bar instead.
xdotool mousemove "$((width / 2))" 2

sleep "$wait_s"
for point in "${clicks[@]}"; do
  # Hover first: the viewer (egui) may miss a click whose move comes in the same frame.
  xdotool mousemove "${point%,*}" "${point#*,}"
  sleep 0.5
  xdotool click 1
  sleep 3
done
# The pointer out of the way (no hover tooltips in the picture).
xdotool mousemove "$((width / 2))" 2
sleep 3

if ! kill -0 "$viewer_pid" 2>/dev/null; then
  echo "error: the viewer exited early:" >&2
  tail -n 30 "$work/viewer.log" >&2
  exit 1
fi
import -window root "$out"
echo "$out: ${width}x${height}, $((SECONDS - start)) s after the viewer started" >&2
