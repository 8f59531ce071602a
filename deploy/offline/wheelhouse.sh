#!/usr/bin/env bash
# Fills deploy/wheels/ with every wheel the image needs (torch 2.13.0, the package's requirements,
# and setuptools/wheel to build the package), so that the image builds with
# `pip install --no-index --find-links`. Run it on a machine with the image's Python (3.11) and
# architecture; it downloads from whatever index pip is configured with.
# Usage: deploy/offline/wheelhouse.sh      (PYTHON=python3.11 to choose the interpreter; EXTRAS as the
#        Dockerfile's build argument, default tune)
set -euo pipefail
cd "$(dirname "$0")/../.."
PY="${PYTHON:-python3}"
"$PY" -c 'import sys; assert sys.version_info[:2] == (3, 11), "the image has Python 3.11; run with PYTHON=python3.11"'
"$PY" deploy/deps.py --extras "${EXTRAS-tune}" > deploy/wheels/requirements.txt
"$PY" -m pip download -q --only-binary=:all: -d deploy/wheels \
  "torch==2.13.0" -r deploy/wheels/requirements.txt "setuptools>=68" wheel
echo "deploy/wheels: $(ls deploy/wheels/*.whl | wc -l) wheels, $(du -sh deploy/wheels | cut -f1)"
