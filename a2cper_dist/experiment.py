"""``python -m a2cper_dist.experiment``: the command; its code is ``a2cper_dist.research.experiment``."""

import sys

from a2cper_dist.research.experiment import main

if __name__ == "__main__":
    sys.exit(main())
