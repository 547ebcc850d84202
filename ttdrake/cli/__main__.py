"""``python -m ttdrake.cli``: the ``ttdrake`` command."""

import sys

from ttdrake.cli import main

sys.exit(main())
