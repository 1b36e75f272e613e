"""`python -m jaxsnake`: the command line of `jaxsnake.cli`."""

import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main())
