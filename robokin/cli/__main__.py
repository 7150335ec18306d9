"""``python -m robokin.cli``: the same command line as ``robokin`` (see docs/commands.md,
"Commands")."""

import sys

from robokin.cli import main

sys.exit(main())
