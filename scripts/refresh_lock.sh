#!/usr/bin/env bash
# Re-resolve requirements.lock (the exact, hashed versions that scripts/setup.sh, .ci/run and the
# extension build install) from the ranges in pyproject.toml, then prove the new lock: build a fresh
# virtual environment from it in a temporary folder, run the full test suite there, and show what
# changed. The lock file is replaced only when the suite passes (or with --no-test).
#   scripts/refresh_lock.sh            re-resolve to the newest versions the ranges allow, test, show
#   scripts/refresh_lock.sh --keep     resolve again, keeping current pins where they still fit
#                                      (after editing a range in pyproject.toml)
#   scripts/refresh_lock.sh --no-test  write the new lock without running the suite
set -euo pipefail
cd "$(dirname "$0")/.."

UV_VERSION=0.13.15          # the resolver; pinned so that two refreshes resolve alike
upgrade=--upgrade
run_tests=1
for arg in "$@"; do
  case "$arg" in
    --keep) upgrade= ;;
    --no-test) run_tests=0 ;;
    *) echo "refresh_lock: unknown option $arg" >&2; exit 2 ;;
  esac
done

work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
python3.11 -m venv "$work/tool"
"$work/tool/bin/python" -m pip install --quiet "uv==$UV_VERSION"

[ -f requirements.lock ] && cp requirements.lock "$work/requirements.lock"
echo "refresh_lock: resolving pyproject.toml [test] for CPython 3.11 on x86-64 Linux"
# setuptools is the build backend of the editable install (setup.sh installs it without build
# isolation, so that nothing unpinned is fetched at set-up); pip is the installer setup.sh uses.
printf 'setuptools>=77\npip>=25\n' > "$work/build.in"
"$work/tool/bin/uv" pip compile pyproject.toml "$work/build.in" --extra test \
  --generate-hashes --python-version 3.11 --python-platform x86_64-manylinux_2_28 \
  --no-header --annotation-style line $upgrade \
  --output-file "$work/requirements.lock" --quiet
{
  echo "# Exact versions with hashes, resolved from pyproject.toml [test] by scripts/refresh_lock.sh"
  echo "# (uv $UV_VERSION, CPython 3.11, x86-64 Linux). Installed by scripts/setup.sh with"
  echo "# pip --require-hashes; the extension build bundles these versions. Do not edit by hand."
  sed "s#$work/##" "$work/requirements.lock"
} > "$work/requirements.lock.new"

if [ "$run_tests" = 1 ]; then
  echo "refresh_lock: building a fresh environment from the new lock and running the suite"
  python3.11 -m venv "$work/venv"
  "$work/venv/bin/python" -m pip install --quiet --require-hashes --no-deps -r "$work/requirements.lock.new"
  "$work/venv/bin/python" -m pip install --quiet --no-deps --no-build-isolation -e .
  "$work/venv/bin/python" -m pytest -q -p no:cacheprovider \
    || { echo "refresh_lock: the suite fails on the new lock; requirements.lock left as it was" >&2; exit 1; }
  "$work/venv/bin/python" -m pip install --quiet --no-deps --no-build-isolation -e .  # re-point the editable install
fi

echo "refresh_lock: changes (old -> new)"
changes=$(diff <(grep -oE '^[a-z0-9._-]+==[^ ]+' requirements.lock 2>/dev/null | sort) \
               <(grep -oE '^[a-z0-9._-]+==[^ ]+' "$work/requirements.lock.new" | sort) | grep -E '^[<>]' || true)
echo "${changes:-  (none)}"
mv "$work/requirements.lock.new" requirements.lock
echo "refresh_lock: wrote requirements.lock; run scripts/setup.sh --fresh to use it here"
