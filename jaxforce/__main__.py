"""``python -m jaxforce``: the same command line as the ``jaxforce`` console script."""

import sys

from jaxforce.cli import main

sys.exit(main())
