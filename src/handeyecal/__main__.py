"""``python -m handeyecal``: the ``handeyecal`` command."""

import sys

from .cli import main

sys.exit(main())
