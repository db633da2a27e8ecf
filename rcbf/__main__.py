"""``python -m rcbf``: the command line (rcbf.cli)."""

import sys

from rcbf.cli import main

if __name__ == "__main__":
    sys.exit(main())
