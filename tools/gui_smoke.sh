#!/usr/bin/env bash
# GUI smoke test: Debian's Blender in a real window under Xvfb, the add-on
# enabled as a legacy add-on, a screenshot of the window checked for content.
#
#   tools/gui_smoke.sh [--expect-tab] [--out out/screenshots/smoke.png]
#
# --expect-tab (or KEYPOSE_GUI_EXPECT_TAB=1): also require the "KeyPose"
# sidebar tab to be registered and shown (see tests/gui/smoke.py).
# BLENDER=/path/to/blender picks another binary (default: blender on PATH).
# Exit 0 ok, 1 failed, 77 skipped (no blender / Xvfb / ImageMagick here).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

OUT="$ROOT/out/screenshots/smoke.png"
ARGS=()
while (($#)); do
  case "$1" in
    --expect-tab) ARGS+=(--expect-tab) ;;
    --out) OUT="$(realpath -m "$2")"; shift ;;
    *) echo "gui_smoke: unknown argument $1" >&2; exit 2 ;;
  esac
  shift
done

BLENDER="${BLENDER:-$(command -v blender || true)}"
CONVERT=/usr/bin/convert; [[ -x $CONVERT ]] || CONVERT="$(command -v convert || true)"
for need in "$BLENDER" "$(command -v Xvfb || true)" "$CONVERT"; do
  if [[ -z "$need" ]]; then
    echo "gui_smoke: SKIP: needs blender, Xvfb and ImageMagick (apt-get install blender xvfb xdotool imagemagick)"
    exit 77
  fi
done

TMP="$(mktemp -d /tmp/keypose-gui-XXXXXX)"
XVFB_PID=""
cleanup() {
  [[ -n "$XVFB_PID" ]] && kill "$XVFB_PID" 2>/dev/null && wait "$XVFB_PID" 2>/dev/null
  rm -rf "$TMP"
}
trap cleanup EXIT

# A free display number: the first without an X lock file.
DISPLAY_NUM=99
while [[ -e /tmp/.X${DISPLAY_NUM}-lock || -e /tmp/.X11-unix/X${DISPLAY_NUM} ]]; do DISPLAY_NUM=$((DISPLAY_NUM + 1)); done
Xvfb ":$DISPLAY_NUM" -screen 0 1600x1000x24 -nolisten tcp >"$TMP/xvfb.log" 2>&1 &
XVFB_PID=$!
for _ in $(seq 50); do [[ -e /tmp/.X11-unix/X${DISPLAY_NUM} ]] && break; sleep 0.1; done
[[ -e /tmp/.X11-unix/X${DISPLAY_NUM} ]] || { cat "$TMP/xvfb.log" >&2; echo "gui_smoke: Xvfb did not start" >&2; exit 1; }
export DISPLAY=":$DISPLAY_NUM"

# Legacy add-on install into throw-away user folders (never ~/.config).
mkdir -p "$TMP/scripts/addons" "$TMP/config"
cp -r keypose_addon "$TMP/scripts/addons/keypose_addon"
find "$TMP/scripts" -name __pycache__ -prune -exec rm -rf {} +
export BLENDER_USER_SCRIPTS="$TMP/scripts" BLENDER_USER_CONFIG="$TMP/config"

mkdir -p "$(dirname "$OUT")"
rm -f "$OUT" "$OUT.json"
set +e
timeout 180 "$BLENDER" --factory-startup --window-geometry 0 0 1600 1000 --no-window-focus \
  --python tests/gui/smoke.py -- --out "$OUT" "${ARGS[@]}" >"$TMP/blender.log" 2>&1
rc=$?
set -e
if ((rc != 0)); then
  tail -30 "$TMP/blender.log" >&2
  echo "gui_smoke: FAILED: blender exited with $rc (124 = timed out)" >&2
  exit 1
fi
[[ -s "$OUT" ]] || { tail -30 "$TMP/blender.log" >&2; echo "gui_smoke: FAILED: no screenshot $OUT" >&2; exit 1; }

# Not blank: real window content has contrast; a black or uniform frame has none.
read -r W H SD < <("$CONVERT" "$OUT" -format '%w %h %[fx:standard_deviation]\n' info:)
echo "gui_smoke: $OUT ${W}x${H}, standard deviation $SD"
if ! awk -v sd="$SD" -v w="$W" -v h="$H" 'BEGIN { exit !(sd > 0.02 && w >= 800 && h >= 500) }'; then
  echo "gui_smoke: FAILED: screenshot is blank or too small" >&2
  exit 1
fi
grep -o '"tab_shown": [a-z]*' "$OUT.json" || true
echo "gui_smoke: ok"
