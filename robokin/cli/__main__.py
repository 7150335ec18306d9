"""``python -m robokin.cli``: the same command line as ``robokin`` (see the README, "Commands")."""

import sys

from robokin.cli import main

sys.exit(main())
