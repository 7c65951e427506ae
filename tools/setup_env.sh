#!/usr/bin/env bash
# Create the project's test environments (idempotent; instant when done).
#
#   tools/setup_env.sh            all venvs + Debian packages
#   tools/setup_env.sh core       only the named venvs (see ORDER below)
#
# Python 3.11 (Blender 4.2 - 5.0):
# .venvs/bpy-4.2, bpy-4.5, bpy-5.0: Blender as a Python module with the numpy
#   that Blender version ships (4.2: 1.24.3; 4.5, 5.0: 1.26.4) and the scipy /
#   scikit-learn the extension bundles for cp311, plus pytest and hypothesis.
# .venvs/core: plain numpy 2.2 / scipy / scikit-learn for the bpy-free core tests.
# Python 3.13 (Blender 5.1+; found on PATH or under pyenv):
# .venvs/bpy-5.2, bpy-5.3: bpy 5.2 LTS / 5.3 with the lowest and the highest
#   NumPy those Blenders accept (2.2.6 / 2.5.5) and the cp313 scipy /
#   scikit-learn the extension bundles.
# .venvs/core-new: the core on the newest NumPy / SciPy / scikit-learn (what
#   another add-on may put into Blender's shared site-packages).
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

# The scipy / scikit-learn pins per Python line are the ones tools/fetch_wheels.py bundles.
TOOLS="joblib==1.5.2 threadpoolctl==3.6.0 pytest==8.4.2 hypothesis==6.140.2"
COMMON="scipy==1.15.3 scikit-learn==1.7.2 $TOOLS"
COMMON313="scipy==1.16.3 scikit-learn==1.7.2 $TOOLS"
declare -A SPEC=(
  [bpy-4.2]="bpy==4.2.23 numpy==1.24.3 $COMMON"
  [bpy-4.5]="bpy==4.5.15 numpy==1.26.4 $COMMON"
  [bpy-5.0]="bpy==5.0.1 numpy==1.26.4 $COMMON"
  [core]="numpy==2.2.6 $COMMON"
  [bpy-5.2]="bpy==5.2.4 numpy==2.2.6 $COMMON313"
  [bpy-5.3]="bpy==5.3.1 numpy==2.5.5 $COMMON313"
  [core-new]="numpy==2.5.5 scipy==1.17.1 scikit-learn==1.10.0 $TOOLS"
)
declare -A PYLINE=([bpy-4.2]=3.11 [bpy-4.5]=3.11 [bpy-5.0]=3.11 [core]=3.11
                   [bpy-5.2]=3.13 [bpy-5.3]=3.13 [core-new]=3.13)
ORDER=(bpy-4.2 bpy-4.5 bpy-5.0 core bpy-5.2 bpy-5.3 core-new)
APT_PACKAGES=(blender xvfb xdotool python3-scipy python3-sklearn python3-numpy python3-pytest
              python3-hypothesis imagemagick)

# -- Pythons for the venvs: bpy 4.2 - 5.0 are built for CPython 3.11 only,
# bpy 5.1+ for CPython 3.13 only.  Looked for on PATH, then under pyenv
# (its shims refuse a version that is not selected, so use the real binaries).
find_python() {  # X.Y -> path of a working CPython X.Y, or nothing
  local want="$1" candidate
  local -a candidates=("python$want" python3)
  local root="${PYENV_ROOT:-${HOME:-/root}/.pyenv}"
  command -v pyenv >/dev/null 2>&1 && root="$(pyenv root 2>/dev/null || echo "$root")"
  candidates+=("$root"/versions/"$want"*/bin/"python$want" /usr/local/bin/"python$want" /usr/bin/"python$want")
  for candidate in "${candidates[@]}"; do
    if "$candidate" -c "import sys, venv, ensurepip; sys.exit(sys.version_info[:2] != tuple(map(int, '$want'.split('.'))))" \
         >/dev/null 2>&1; then
      "$candidate" -c 'import sys; print(sys.executable)'; return 0
    fi
  done
  return 0
}
declare -A PYTHONS=([3.11]="$(find_python 3.11)" [3.13]="$(find_python 3.13)")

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
  local python="${PYTHONS[${PYLINE[$1]}]}"
  rm -rf "$dir"
  "$python" -m venv "$dir"
  "$dir/bin/python" -m pip install --quiet --disable-pip-version-check $spec
  # Verify: everything imports together, with the pinned numpy (no silent upgrade).
  local want_numpy
  want_numpy="$(tr ' ' '\n' <<<"$spec" | sed -n 's/^numpy==//p')"
  local want_scipy want_sklearn
  want_scipy="$(tr ' ' '\n' <<<"$spec" | sed -n 's/^scipy==//p')"
  want_sklearn="$(tr ' ' '\n' <<<"$spec" | sed -n 's/^scikit-learn==//p')"
  local check="import numpy, scipy, sklearn, pytest, hypothesis
assert numpy.__version__ == '$want_numpy', ('numpy', numpy.__version__)
assert (scipy.__version__, sklearn.__version__) == ('$want_scipy', '$want_sklearn'), (scipy.__version__, sklearn.__version__)"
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
  line="${PYLINE[$name]}"
  if [[ -z "${PYTHONS[$line]}" ]]; then
    echo "setup_env: CPython $line not found (on PATH or under pyenv): .venvs/$name cannot be built;" \
         "install Python $line (e.g. \`pyenv install $line\`) - bpy for $name is built for CPython $line only" >&2
    exit 1
  fi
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
