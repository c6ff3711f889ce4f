#!/usr/bin/env bash
# Set up .venv with migration and its test extra; safe to run again (it only adds what is missing).
#
# torch: if the environment has no torch yet, install torch==2.13.0 first. On the project's
# machines that version lies on disk as a CPU wheel, so nothing large is downloaded; elsewhere pip
# takes the platform's default build. An environment that already has a torch keeps it: the
# project asks only for a range (see pyproject.toml). To use your own CUDA torch, install the
# project into your own environment instead: `pip install -e ".[test]"`.
set -euo pipefail
cd "$(dirname "$0")/.."
python=${PYTHON:-python3}
venv=.venv
if [ ! -x "$venv/bin/python" ]; then
  "$python" -m venv "$venv"
fi
pip=("$venv/bin/python" -m pip install --quiet --disable-pip-version-check)
if ! "$venv/bin/python" -c "import torch" 2>/dev/null; then
  "${pip[@]}" "torch==2.13.0"
fi
"${pip[@]}" -e ".[test]"
