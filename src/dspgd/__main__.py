"""``python -m dspgd``: the command line (:func:`dspgd.cli.main`)."""

import sys

from dspgd.cli import main

sys.exit(main())
