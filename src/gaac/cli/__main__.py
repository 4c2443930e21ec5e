"""``python -m gaac.cli``: the ``gaac`` command."""

import sys

from gaac.cli import main

sys.exit(main())
