"""``python -m a2cper_dist.evaluate``: the command; its code is ``a2cper_dist.use.evaluate``."""

import sys

from a2cper_dist.use.evaluate import main

if __name__ == "__main__":
    sys.exit(main())
