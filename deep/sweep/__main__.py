"""``python -m deep.sweep sweep|report ...``: the sweep subcommands without the main CLI."""

import sys

from deep.sweep.cli import main

sys.exit(main())
