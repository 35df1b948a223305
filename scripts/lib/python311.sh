# Sourced by the set-up scripts: python311 prints the first Python 3.11 among $PYTHON, python3.11
# and python3 (the bpy and mediapipe wheels are built for 3.11), or nothing.
python311() {
  local candidate
  for candidate in "${PYTHON:-}" python3.11 python3; do
    [ -n "$candidate" ] || continue
    if command -v "$candidate" >/dev/null 2>&1 && \
       "$candidate" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' 2>/dev/null; then
      echo "$candidate"; return 0
    fi
  done
  return 0
}
