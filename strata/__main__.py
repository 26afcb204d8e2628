"""`python -m strata` is the same as the `strata` console script."""

import sys

from strata.cli import main

sys.exit(main())
