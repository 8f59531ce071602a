"""Prints the package's runtime requirements from pyproject.toml, one a line, without torch.

The image installs torch, then these, then the package itself with --no-deps, each in its own
layer, so that a change to the code re-installs neither torch nor Ray. ``--extras tune,...`` adds
those optional-dependency groups (the image takes ``tune``, so that ``python -m a2cper_dist.tune
--address`` runs its trials on the compose cluster).
Usage: python3 deploy/deps.py [pyproject.toml] [--extras NAME,NAME]
"""

import argparse
import re
import sys

import tomllib

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("pyproject", nargs="?", default="pyproject.toml")
parser.add_argument("--extras", default="", help="comma-separated optional-dependency groups to add")
args = parser.parse_args()
with open(args.pyproject, "rb") as f:
    project = tomllib.load(f)["project"]
deps = list(project["dependencies"])
for name in filter(None, (e.strip() for e in args.extras.split(","))):
    if name not in project.get("optional-dependencies", {}):
        sys.exit(f"deps.py: no extra {name!r} in {args.pyproject}")
    deps += project["optional-dependencies"][name]
for dep in deps:
    if re.match(r"torch\b", dep):
        continue
    print(dep)
