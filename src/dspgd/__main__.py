"""``python -m dspgd``: the command line (:func:`dspgd.cli.main.main`)."""

import sys

from dspgd.cli.main import main

sys.exit(main())
