"""``python -m jaxgran.cli``."""

import sys

from . import main

sys.exit(main())
