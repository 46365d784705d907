"""``python -m mazone``: the ``mazone`` command line (:mod:`mazone.cli`)."""

import sys

from mazone.cli import main

if __name__ == "__main__":
    sys.exit(main())
