"""``python -m limbd`` is the same face as the ``limbd`` console script."""

import sys

from limbd.cli import main

sys.exit(main())
