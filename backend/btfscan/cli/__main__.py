"""`python -m btfscan.cli`: the `btfscan` command."""

import sys

from btfscan.cli import main

sys.exit(main())
