#!/bin/sh
# Install the service's runtime into a new virtual environment:
#
#     deploy/docker/install.sh VENV PROJECT_DIR
#
# The one source of the image's Python dependencies is the project's pyproject.toml: `pip install .`
# with no extras (so no torch, no training or test tools). The Dockerfile's builder stage runs this
# script; tests/test_deploy_docker.py runs the same script into a temporary venv and starts the server
# from it. PYTHON picks the interpreter (default python3); pip's own settings (PIP_NO_CACHE_DIR,
# PIP_INDEX_URL, ...) pass through.
set -eu

if [ "$#" -ne 2 ]; then
    echo "usage: $0 VENV PROJECT_DIR" >&2
    exit 2
fi
venv="$1"
project="$2"

"${PYTHON:-python3}" -m venv "$venv"
"$venv/bin/python" -m pip install --disable-pip-version-check --no-input "$project"
# The running service needs neither pip nor setuptools: leave them out of the runtime.
"$venv/bin/python" -m pip uninstall --disable-pip-version-check --yes pip setuptools
