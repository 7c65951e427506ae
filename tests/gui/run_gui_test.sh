#!/usr/bin/env bash
# KeyPose panel + map picker in a REAL Blender window under Xvfb, driven by xdotool.
#
#   bash tests/gui/run_gui_test.sh [--docs DIR] [--out DIR] [--keep] [--only build-cancel]
#
# Starts Xvfb (1600x1000x24) on a free display, installs keypose_addon as a
# legacy add-on into throw-away user folders, runs Debian's Blender 3.4
# (BLENDER=... for another binary) with tests/gui/test_panel_gui.py, and
# performs the mouse/keyboard requests that script writes into a handshake
# folder (see its docstring).  Screenshots and result.json go to --out
# (default out/gui); --only build-cancel runs the cancelled large build alone
# (no screenshots); with --docs DIR the screenshots are also cropped into
# DIR/screenshot_{panel,picker,detail}.png.
# Exit 0 passed, 1 failed, 77 skipped (blender / Xvfb / xdotool / ImageMagick missing).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
cd "$ROOT"

OUT="$ROOT/out/gui"
DOCS=""
KEEP=0
ONLY=()
while (($#)); do
  case "$1" in
    --out) OUT="$(realpath -m "$2")"; shift ;;
    --docs) DOCS="$(realpath -m "$2")"; shift ;;
    --keep) KEEP=1 ;;
    --only) ONLY=(--only "$2"); shift ;;
    *) echo "run_gui_test: unknown argument $1" >&2; exit 2 ;;
  esac
  shift
done

BLENDER="${BLENDER:-$(command -v blender || true)}"
CONVERT=/usr/bin/convert; [[ -x $CONVERT ]] || CONVERT="$(command -v convert || true)"
for need in "$BLENDER" "$(command -v Xvfb || true)" "$(command -v xdotool || true)" "$CONVERT"; do
  if [[ -z "$need" ]]; then
    echo "run_gui_test: SKIP: needs blender, Xvfb, xdotool and ImageMagick (apt-get install blender xvfb xdotool imagemagick)"
    exit 77
  fi
done
[[ -f sample_blends/fighter.blend ]] || { echo "run_gui_test: SKIP: sample_blends/fighter.blend missing"; exit 77; }

TMP="$(mktemp -d /tmp/keypose-guitest-XXXXXX)"
XVFB_PID=""
BLENDER_PID=""
cleanup() {
  [[ -n "$BLENDER_PID" ]] && kill "$BLENDER_PID" 2>/dev/null || true
  [[ -n "$XVFB_PID" ]] && kill "$XVFB_PID" 2>/dev/null && wait "$XVFB_PID" 2>/dev/null || true
  if ((KEEP)); then echo "run_gui_test: kept $TMP"; else rm -rf "$TMP"; fi
}
trap cleanup EXIT

DISPLAY_NUM=90
while [[ -e /tmp/.X${DISPLAY_NUM}-lock || -e /tmp/.X11-unix/X${DISPLAY_NUM} ]]; do DISPLAY_NUM=$((DISPLAY_NUM + 1)); done
Xvfb ":$DISPLAY_NUM" -screen 0 1600x1000x24 -nolisten tcp >"$TMP/xvfb.log" 2>&1 &
XVFB_PID=$!
for _ in $(seq 50); do [[ -e /tmp/.X11-unix/X${DISPLAY_NUM} ]] && break; sleep 0.1; done
[[ -e /tmp/.X11-unix/X${DISPLAY_NUM} ]] || { cat "$TMP/xvfb.log" >&2; echo "run_gui_test: Xvfb did not start" >&2; exit 1; }
export DISPLAY=":$DISPLAY_NUM"

mkdir -p "$TMP/scripts/addons" "$TMP/config" "$TMP/hs"
cp -r keypose_addon "$TMP/scripts/addons/keypose_addon"
find "$TMP/scripts" -name __pycache__ -prune -exec rm -rf {} +
export BLENDER_USER_SCRIPTS="$TMP/scripts" BLENDER_USER_CONFIG="$TMP/config"

mkdir -p "$OUT"
rm -f "$OUT"/*.png "$OUT/result.json"
"$BLENDER" --factory-startup --window-geometry 0 0 1600 1000 --no-window-focus \
  --python tests/gui/test_panel_gui.py -- --handshake "$TMP/hs" --out "$OUT" "${ONLY[@]}" >"$OUT/blender.log" 2>&1 &
BLENDER_PID=$!

# The driver: perform each request Blender writes, in order, until it finishes.
n=1
deadline=$((SECONDS + 600))   # a loaded machine (shared cores) takes over 5 minutes
while kill -0 "$BLENDER_PID" 2>/dev/null && [[ ! -e "$TMP/hs/finished" ]]; do
  if ((SECONDS > deadline)); then echo "run_gui_test: FAILED: timed out" >&2; break; fi
  req="$TMP/hs/req_$n.json"
  if [[ -e $req ]]; then
    read -r DO X Y X2 Y2 MODS KEY < <(python3 - "$req" <<'EOF'
import json, sys
r = json.load(open(sys.argv[1]))
print(r["do"], r["x"], r["y"], r.get("x2", 0), r.get("y2", 0), "+".join(r.get("mods", [])) or "-", r.get("key", "-"))
EOF
)
    case "$DO" in
      move) xdotool mousemove "$X" "$Y" ;;
      click)
        xdotool mousemove "$X" "$Y"; sleep 0.15
        if [[ $MODS != "-" ]]; then
          xdotool keydown "$MODS"; sleep 0.1; xdotool click 1; sleep 0.1; xdotool keyup "$MODS"
        else
          xdotool click 1
        fi ;;
      drag)
        # hover first (Blender activates a resize zone on mouse move), then
        # start with small steps so the drag is recognised as one
        xdotool mousemove "$((X + 12))" "$Y"; sleep 0.2; xdotool mousemove "$X" "$Y"; sleep 0.3
        xdotool mousedown 1; sleep 0.2
        for f in 0.01 0.03 0.06 0.1 0.25 0.5 0.75 1.0; do
          xdotool mousemove "$(python3 -c "print(round($X + ($X2 - $X) * $f))")" "$(python3 -c "print(round($Y + ($Y2 - $Y) * $f))")"
          sleep 0.1
        done
        xdotool mouseup 1 ;;
      key) xdotool key "$KEY" ;;
      scroll)   # X2 wheel clicks, down (>0) or up (<0)
        xdotool mousemove "$X" "$Y"; sleep 0.2
        if ((X2 > 0)); then xdotool click --repeat "$X2" --delay 40 5; else xdotool click --repeat "$((-X2))" --delay 40 4; fi ;;
      *) echo "run_gui_test: unknown request $DO" >&2 ;;
    esac
    echo "run_gui_test: request $n: $DO $X $Y $MODS $KEY"
    touch "$TMP/hs/done_$n"
    n=$((n + 1))
  else
    sleep 0.05
  fi
done
for _ in $(seq 100); do kill -0 "$BLENDER_PID" 2>/dev/null || break; sleep 0.1; done
rc=1
[[ -e "$TMP/hs/finished" ]] && rc="$(cat "$TMP/hs/finished")"
BLENDER_PID=""

grep -E "^test_panel_gui:" "$OUT/blender.log" || true
if grep -nE "^Traceback|Error: Python|rna_uiItem|property not found|KeyPose overlay:" "$OUT/blender.log" >&2; then
  echo "run_gui_test: FAILED: errors in the Blender log ($OUT/blender.log)" >&2
  rc=1
fi
if [[ "$rc" != 0 ]]; then
  tail -40 "$OUT/blender.log" >&2
  echo "run_gui_test: FAILED (exit $rc); see $OUT" >&2
  exit 1
fi

if [[ -n "$DOCS" ]]; then
  mkdir -p "$DOCS"
  python3 - "$OUT/result.json" "$OUT" "$DOCS" "$CONVERT" <<'EOF'
import json, subprocess, sys
res, out, docs, convert = sys.argv[1:]
crops = json.load(open(res))["crops"]
# the route preview is a shot of the picker's viewport while a key pose is hovered
for name, crop, target in (("panel", "panel", "screenshot_panel.png"), ("picker", "picker", "screenshot_picker.png"),
                           ("detail", "detail", "screenshot_detail.png"),
                           ("route_1_on", "picker", "screenshot_route.png")):
    x, y, w, h = crops[crop]
    subprocess.run([convert, f"{out}/{name}.png", "-crop", f"{w}x{h}+{x}+{y}", "+repage",
                    "-strip", f"{docs}/{target}"], check=True)
    print("run_gui_test: wrote", f"{docs}/{target}", f"{w}x{h}")
EOF
fi
echo "run_gui_test: 1 passed, 0 failed"
