"""``python -m a2cper_dist.tune``: the command; its code is ``a2cper_dist.research.tune``."""

import sys

from a2cper_dist.research.tune import main

if __name__ == "__main__":
    sys.exit(main())
