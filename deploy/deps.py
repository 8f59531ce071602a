"""Prints the package's runtime requirements from pyproject.toml, one a line, without torch.

The image installs torch, then these, then the package itself with --no-deps, each in its own
layer, so that a change to the code re-installs neither torch nor Ray.
Usage: python3 deploy/deps.py [pyproject.toml]
"""

import re
import sys

import tomllib

with open(sys.argv[1] if len(sys.argv) > 1 else "pyproject.toml", "rb") as f:
    deps = tomllib.load(f)["project"]["dependencies"]
for dep in deps:
    if re.match(r"torch\b", dep):
        continue
    print(dep)
