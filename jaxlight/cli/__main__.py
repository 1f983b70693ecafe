"""``python -m jaxlight.cli``: the same as the ``jaxlight`` command."""

import sys

from . import main

if __name__ == "__main__":
    sys.exit(main())
