"""`python -m rcbf`: the same entry point as the `rcbf` console script."""

import sys

from rcbf.cli.main import main

sys.exit(main())
