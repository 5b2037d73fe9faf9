"""``python -m trials.cli``: the ``dagrd`` command."""

import sys

from trials.cli import main

sys.exit(main())
