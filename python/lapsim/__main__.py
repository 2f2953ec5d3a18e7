"""``python -m lapsim``: the same as the ``lapsim`` console script."""

import sys

from lapsim.cli import main

sys.exit(main())
