"""``python -m jaxlight.bench``: the same as ``jaxlight bench`` (see :mod:`.driver`)."""

import sys

from .driver import main

if __name__ == "__main__":
    sys.exit(main())
