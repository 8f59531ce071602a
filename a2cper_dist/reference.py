"""``python -m a2cper_dist.reference``: the command; its code is ``a2cper_dist.research.reference``."""

import sys

from a2cper_dist.research.reference import main

if __name__ == "__main__":
    sys.exit(main())
