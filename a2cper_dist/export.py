"""``python -m a2cper_dist.export``: the command; its code is ``a2cper_dist.use.export``."""

import sys

from a2cper_dist.use.export import main

if __name__ == "__main__":
    sys.exit(main())
