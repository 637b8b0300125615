#!/usr/bin/env bash
# Creates .venv at the repository root with the pinned packages of python/requirements.txt
# (the iceoryx2 0.10.0 wheel, numpy, scipy, clarabel). Safe to run again: an up-to-date venv is
# left as it is. The Python stages' tests call it when .venv is missing; .ci/run calls it first.
set -euo pipefail
cd "$(dirname "$0")/.."
req=python/requirements.txt
stamp=.venv/.stem-requirements
if [ -x .venv/bin/python ] && [ -f "$stamp" ] && cmp -s "$req" "$stamp"; then
  exit 0
fi
python3 -m venv .venv
.venv/bin/python -m pip install --quiet --disable-pip-version-check -r "$req"
cp "$req" "$stamp"
echo "python/setup.sh: .venv ready ($(.venv/bin/python --version))"
