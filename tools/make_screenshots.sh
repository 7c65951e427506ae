#!/usr/bin/env bash
# Refresh the add-on screenshots in docs/ from a real Blender window (Xvfb):
#   docs/screenshot_panel.png    the KeyPose sidebar tab with the latent map
#   docs/screenshot_picker.png   the map picker over the 3D viewport
#   docs/screenshot_detail.png   nearby postures as coloured ghosts + the Detail list
#   docs/screenshot_route.png    the route preview (floor path and end ghost) of a hovered key pose
# They are the screenshots of the GUI test (tests/gui/run_gui_test.sh), which
# also checks what they show; exit 77 when blender/Xvfb/xdotool are missing.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
exec bash "$ROOT/tests/gui/run_gui_test.sh" --docs "$ROOT/docs" "$@"
