#!/usr/bin/env bash
# The keypoint extra (articula[keypoints]: MediaPipe Pose) in an environment of its own,
# ./.venv-keypoints: requirements.lock's exact versions plus requirements-keypoints.lock's (the
# packages MediaPipe adds, resolved beside numpy 1.26.4 and requirements.lock's other pins), all
# installed with pip --require-hashes. The main ./.venv is never touched. See docs/keypoints.md.
#   scripts/setup_keypoints.sh           build .venv-keypoints (or complete it) from the two locks
#   scripts/setup_keypoints.sh --fresh   delete .venv-keypoints first and build it anew (CI)
#   scripts/setup_keypoints.sh --relock  re-resolve requirements-keypoints.lock with uv, keeping
#                                        requirements.lock's pins as constraints; then build
set -euo pipefail
cd "$(dirname "$0")/.."

UV_VERSION=0.13.15  # the resolver of scripts/refresh_lock.sh, so that both locks resolve alike
VENV=.venv-keypoints
fresh=0
relock=0
for arg in "$@"; do
  case "$arg" in
    --fresh) fresh=1 ;;
    --relock) relock=1 ;;
    *) echo "setup_keypoints: unknown option $arg (use --fresh, --relock)" >&2; exit 2 ;;
  esac
done

. scripts/lib/python311.sh
python=$(python311)
[ -n "$python" ] || { echo "setup_keypoints: Python 3.11 is required (the bpy and mediapipe wheels)" >&2; exit 1; }
# opencv-contrib-python is the GUI build of cv2: beside scripts/setup.sh's X11/GL libraries it needs GLib
for lib in libGL.so.1 libgthread-2.0.so.0; do
  ldconfig -p 2>/dev/null | grep -q "$lib" || {
    echo "setup_keypoints: $lib is missing (opencv-contrib-python's cv2 loads it). Run, as root:" >&2
    echo "       apt-get install -y --no-install-recommends libgl1 libglib2.0-0" >&2; exit 1; }
done

if [ "$relock" = 1 ]; then
  work=$(mktemp -d)
  trap 'rm -rf "$work"' EXIT
  "$python" -m venv "$work/tool"
  "$work/tool/bin/python" -m pip install --quiet --disable-pip-version-check "uv==$UV_VERSION" \
    2> >(grep -v -e "is ignored: it is neither a file nor a directory" >&2)
  grep -oE '^[A-Za-z0-9._-]+==[^ ]+' requirements.lock > "$work/main.txt"
  printf 'setuptools>=77\npip>=25\n' > "$work/build.in"
  echo "setup_keypoints: resolving pyproject.toml [test,keypoints] with requirements.lock's pins as constraints"
  "$work/tool/bin/uv" pip compile pyproject.toml "$work/build.in" --extra test --extra keypoints \
    -c "$work/main.txt" --generate-hashes --python-version 3.11 --python-platform x86_64-manylinux_2_28 \
    --no-header --annotation-style line --output-file "$work/full.txt" --quiet
  # keep the packages requirements.lock does not hold (each: its pin line, hashes, annotation)
  {
    echo "# The packages articula[keypoints] adds to requirements.lock: exact versions with hashes, resolved by"
    echo "# scripts/setup_keypoints.sh --relock (uv $UV_VERSION, CPython 3.11, x86-64 Linux) with requirements.lock's"
    echo "# pins as constraints. Installed into .venv-keypoints after requirements.lock. Do not edit by hand."
    awk -v main="$work/main.txt" '
      BEGIN { while ((getline line < main) > 0) { split(line, p, "=="); held[tolower(p[1])] = 1 } }
      /^[A-Za-z0-9._-]+==/ { split($1, p, "=="); keep = !(tolower(p[1]) in held) }
      /^[A-Za-z0-9._-]+==/ || /^    / { if (keep) print }' "$work/full.txt" | sed "s#$work/##g"
  } > requirements-keypoints.lock
  echo "setup_keypoints: wrote requirements-keypoints.lock:"
  grep -oE '^[A-Za-z0-9._-]+==[^ ]+' requirements-keypoints.lock | paste -sd ' ' | fold -s -w 100 | sed 's/^/  /'
fi

[ "$fresh" = 1 ] && rm -rf "$VENV"
[ -x "$VENV/bin/python" ] || "$python" -m venv "$VENV"
pip_install() {  # quiet, without the notes some machines' pip.conf adds about absent local indexes
  "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check "$@" \
    2> >(grep -v -e "is ignored: it is neither a file nor a directory" -e "BuildBackendWarning" >&2)
}
pip_install "$(grep -oE '^pip==[^ ]+' requirements.lock)"
pip_install --require-hashes --no-deps -r requirements.lock
before=$(du -sk "$VENV" | cut -f1)
started=$(date +%s)
# one pip call for both locks would let pip order the two OpenCV wheels as it likes; installed after
# requirements.lock, opencv-contrib-python's cv2 (a superset of the headless one, same version)
# overwrites the headless files, and both distributions stay recorded as installed
pip_install --require-hashes --no-deps -r requirements-keypoints.lock
seconds=$(( $(date +%s) - started ))
added=$(( $(du -sk "$VENV" | cut -f1) - before ))
PYTHONWARNINGS=ignore pip_install --no-deps --no-build-isolation -e .
conflicts=$("$VENV/bin/python" -m pip check --disable-pip-version-check 2>&1 | grep -v -e "is not supported on this platform" \
  -e "is ignored: it is neither" -e "^No broken requirements" || true)
[ -z "$conflicts" ] || { echo "$conflicts" >&2; echo "setup_keypoints: the installed set is inconsistent (above)" >&2; exit 1; }
"$VENV/bin/python" - <<'EOF' || { echo "setup_keypoints: the keypoint working set does not import (above)" >&2; exit 1; }
import cv2
import mediapipe
import numpy
from mediapipe.python.solutions.pose import Pose

assert numpy.__version__ == "1.26.4", numpy.__version__
with Pose(static_image_mode=True, model_complexity=1) as pose:  # the landmark model inside the wheel
    pose.process(numpy.zeros((64, 64, 3), numpy.uint8))
print(f"setup_keypoints: mediapipe {mediapipe.__version__}, cv2 {cv2.__version__} "
      f"(contrib modules: {hasattr(cv2, 'xfeatures2d')}), numpy {numpy.__version__}")
EOF
echo "setup_keypoints: $VENV ready; requirements-keypoints.lock installed in $seconds s and added $(( added / 1024 )) MiB"
