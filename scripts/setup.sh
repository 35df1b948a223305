#!/usr/bin/env bash
# Articula set-up on Debian/Ubuntu with Python 3.11: checks the system libraries Blender's bpy
# wheel needs (X11 client libraries and Mesa's software EGL/GL for Workbench renders), creates
# ./.venv, installs Articula with the exact, hashed versions of requirements.lock (the tested set;
# scripts/refresh_lock.sh re-resolves it), then runs the demo headless.
#   scripts/setup.sh                    set up and run the demo (writes demo_out/)
#   scripts/setup.sh --no-demo          set up only
#   scripts/setup.sh --fresh --no-demo  delete .venv first and build it anew from the lock (CI)
set -euo pipefail
cd "$(dirname "$0")/.."

run_demo=1
fresh=0
for arg in "$@"; do
  case "$arg" in
    --no-demo) run_demo=0 ;;
    --fresh) fresh=1 ;;
    *) echo "setup: unknown option $arg (use --no-demo, --fresh)" >&2; exit 2 ;;
  esac
done

. scripts/lib/python311.sh
python=$(python311)
if [ -z "$python" ]; then
  echo "setup: Python 3.11 is required (Blender 5.0's bpy wheel is built for it)." >&2
  echo "       On Debian 12: apt-get install python3 python3-venv" >&2
  exit 1
fi

# shared libraries bpy loads, and the Debian packages that provide them
declare -A packages=(
  [libEGL.so.1]=libegl1 [libEGL_mesa.so.0]=libegl-mesa0 [libGL.so.1]=libgl1 [libX11.so.6]=libx11-6
  [libXi.so.6]=libxi6 [libXrender.so.1]=libxrender1 [libXfixes.so.3]=libxfixes3 [libXext.so.6]=libxext6
  [libxkbcommon.so.0]=libxkbcommon0 [libSM.so.6]=libsm6 [libXxf86vm.so.1]=libxxf86vm1
)
missing=()
for lib in "${!packages[@]}"; do
  ldconfig -p 2>/dev/null | grep -q "$lib" || missing+=("${packages[$lib]}")
done
[ -e /usr/lib/x86_64-linux-gnu/dri/swrast_dri.so ] || [ -e /usr/lib/x86_64-linux-gnu/dri/kms_swrast_dri.so ] || \
  ldconfig -p | grep -q libgallium || missing+=(libgl1-mesa-dri)
if [ ${#missing[@]} -gt 0 ]; then
  install_cmd="apt-get install -y --no-install-recommends ${missing[*]}"
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "setup: installing system libraries: ${missing[*]}"
    apt-get update -qq && $install_cmd
  elif command -v sudo >/dev/null && sudo -n true 2>/dev/null; then
    echo "setup: installing system libraries: ${missing[*]}"
    sudo apt-get update -qq && sudo $install_cmd
  else
    echo "setup: Blender needs system libraries that are missing. Run, as root:" >&2
    echo "       $install_cmd" >&2
    exit 1
  fi
fi

[ "$fresh" = 1 ] && rm -rf .venv
[ -x .venv/bin/python ] || "$python" -m venv .venv
# Every package at the locked version and hash, nothing resolved on the day; then Articula itself,
# editable, built with the locked setuptools (no build isolation: no unpinned download).
lock_pip=$(grep -oE '^pip==[^ ]+' requirements.lock)
pip_install() {  # quiet, without the notes some machines' pip.conf adds about absent local indexes
  .venv/bin/python -m pip install --quiet --disable-pip-version-check "$@" \
    2> >(grep -v -e "is ignored: it is neither a file nor a directory" -e "BuildBackendWarning" >&2)
}
pip_install "$lock_pip"
pip_install --require-hashes --no-deps -r requirements.lock
PYTHONWARNINGS=ignore pip_install --no-deps --no-build-isolation -e .
# pip check: every requirement met by the locked set (bpy's wheel tag is newer than pip's platform
# list, so its "not supported on this platform" line is not a conflict)
conflicts=$(.venv/bin/python -m pip check --disable-pip-version-check 2>&1 | grep -v -e "is not supported on this platform" \
  -e "is ignored: it is neither" -e "^No broken requirements" || true)
[ -z "$conflicts" ] || { echo "$conflicts" >&2; echo "setup: the installed set is inconsistent (above)" >&2; exit 1; }
.venv/bin/python -c "import bpy, numpy; assert numpy.__version__ == '1.26.4', numpy.__version__" \
  || { echo "setup: bpy does not import in .venv (see the error above)" >&2; exit 1; }
echo "setup: .venv holds requirements.lock's versions:"
.venv/bin/python -m pip list --format=freeze --exclude-editable --disable-pip-version-check 2>/dev/null \
  | paste -sd ' ' | fold -s -w 100 | sed 's/^/  /'

if [ "$run_demo" = 1 ]; then
  .venv/bin/python -m headless_runner demo --out demo_out
fi
