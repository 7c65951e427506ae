#!/usr/bin/env bash
# Create the project's test environments (idempotent; instant when done).
#
#   tools/setup_env.sh            all venvs + Debian packages
#   tools/setup_env.sh core       only the named venvs (core bpy-4.2 bpy-4.5 bpy-5.0)
#
# .venvs/bpy-4.2, bpy-4.5, bpy-5.0: Blender as a Python module with the numpy
#   that Blender version ships (4.2: 1.24.3; 4.5, 5.0: 1.26.4) and the scipy /
#   scikit-learn the extension bundles, plus pytest and hypothesis.
# .venvs/core: plain numpy/scipy/scikit-learn for the bpy-free core tests.
# Debian (root only): blender 3.4 (legacy add-on tier), xvfb/xdotool/imagemagick
#   (GUI smoke tier), python3-* libraries for Debian Blender's system python.
#
# Each venv has a stamp file holding its package spec; a venv whose stamp
# matches is left alone, a different spec rebuilds it.  Venvs are built in
# parallel (pip is mostly download/unpack bound; each bpy wheel is ~350 MB).
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
VENVS="$ROOT/.venvs"
mkdir -p "$VENVS"

COMMON="scipy==1.15.3 scikit-learn==1.7.2 joblib==1.5.2 threadpoolctl==3.6.0 pytest==8.4.2 hypothesis==6.140.2"
declare -A SPEC=(
  [bpy-4.2]="bpy==4.2.23 numpy==1.24.3 $COMMON"
  [bpy-4.5]="bpy==4.5.15 numpy==1.26.4 $COMMON"
  [bpy-5.0]="bpy==5.0.1 numpy==1.26.4 $COMMON"
  [core]="numpy==2.2.6 $COMMON"
)
ORDER=(bpy-4.2 bpy-4.5 bpy-5.0 core)
APT_PACKAGES=(blender xvfb xdotool python3-scipy python3-sklearn python3-numpy python3-pytest
              python3-hypothesis imagemagick)

# -- Python for the venvs: bpy 4.2 - 5.0 are built for CPython 3.11 only.
PYTHON=""
for candidate in python3.11 python3; do
  if command -v "$candidate" >/dev/null 2>&1 &&
     "$candidate" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' 2>/dev/null; then
    PYTHON="$(command -v "$candidate")"; break
  fi
done
if [[ -z "$PYTHON" ]]; then
  echo "setup_env: CPython 3.11 is required (bpy 4.2-5.0 wheels are cp311 only)" >&2
  exit 1
fi

# -- Debian packages ----------------------------------------------------------
apt_missing=()
for pkg in "${APT_PACKAGES[@]}"; do
  dpkg -s "$pkg" >/dev/null 2>&1 || apt_missing+=("$pkg")
done
if ((${#apt_missing[@]})); then
  if [[ "$(id -u)" == 0 ]]; then
    echo "setup_env: apt-get install ${apt_missing[*]}"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq --no-install-recommends "${apt_missing[@]}" >"$VENVS/apt.log" 2>&1 ||
      { tail -20 "$VENVS/apt.log" >&2; echo "setup_env: apt-get install failed" >&2; exit 1; }
  else
    echo "setup_env: not root, Debian packages missing: ${apt_missing[*]}"
    echo "setup_env: the Blender 3.4 and GUI tiers will skip (sudo apt-get install ${apt_missing[*]})"
  fi
fi

# -- venvs ---------------------------------------------------------------------
build_venv() {  # name -> builds .venvs/name, log in .venvs/name.log
  local name="$1" dir="$VENVS/$1" spec="${SPEC[$1]}"
  rm -rf "$dir"
  "$PYTHON" -m venv "$dir"
  "$dir/bin/python" -m pip install --quiet --disable-pip-version-check $spec
  # Verify: everything imports together, with the pinned numpy (no silent upgrade).
  local want_numpy
  want_numpy="$(tr ' ' '\n' <<<"$spec" | sed -n 's/^numpy==//p')"
  local check="import numpy, scipy, sklearn, pytest, hypothesis
assert numpy.__version__ == '$want_numpy', ('numpy', numpy.__version__)
assert scipy.__version__ == '1.15.3' and sklearn.__version__ == '1.7.2'"
  if [[ "$name" == bpy-* ]]; then
    check="import bpy
$check
print('bpy', bpy.app.version_string, 'numpy', numpy.__version__)"
  else
    check="$check
print('numpy', numpy.__version__)"
  fi
  "$dir/bin/python" -c "$check"
  printf '%s\n' "$spec" >"$dir/.keypose-stamp"
}

pending=()
for name in "${@:-${ORDER[@]}}"; do
  [[ -n "${SPEC[$name]+x}" ]] || { echo "setup_env: unknown venv $name (known: ${ORDER[*]})" >&2; exit 2; }
  stamp="$VENVS/$name/.keypose-stamp"
  if [[ -f "$stamp" && "$(cat "$stamp")" == "${SPEC[$name]}" && -x "$VENVS/$name/bin/python" ]]; then
    continue
  fi
  pending+=("$name")
done

if ((${#pending[@]} == 0)); then
  echo "setup_env: venvs up to date (${*:-${ORDER[*]}})"
  exit 0
fi

echo "setup_env: building ${pending[*]} (logs in .venvs/<name>.log)"
declare -A PIDS=()
start=$SECONDS
for name in "${pending[@]}"; do
  ( build_venv "$name" ) >"$VENVS/$name.log" 2>&1 &
  PIDS[$name]=$!
done
failed=()
for name in "${pending[@]}"; do
  if wait "${PIDS[$name]}"; then
    echo "setup_env: $name ok: $(tail -1 "$VENVS/$name.log")"
  else
    failed+=("$name")
    echo "setup_env: $name FAILED; last lines of .venvs/$name.log:" >&2
    grep -v "is ignored: it is neither" "$VENVS/$name.log" | tail -15 >&2
  fi
done
echo "setup_env: done in $((SECONDS - start)) s"
((${#failed[@]} == 0)) || { echo "setup_env: failed: ${failed[*]}" >&2; exit 1; }
