"""``python -m lapsim``: the same as the ``lapsim`` console script."""

import sys

from .cli import main

sys.exit(main())
