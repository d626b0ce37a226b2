"""``python -m dspgd``: the same as the ``dspgd`` command."""

import sys

from dspgd.cli import main

sys.exit(main())
