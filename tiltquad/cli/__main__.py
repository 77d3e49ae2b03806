"""``python -m tiltquad.cli``: the `tiltquad` command."""

import sys

from . import main

sys.exit(main())
