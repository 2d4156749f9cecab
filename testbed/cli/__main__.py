"""``python -m testbed.cli``: the console script without its installed wrapper."""

import sys

from testbed.cli.entry import main

sys.exit(main())
