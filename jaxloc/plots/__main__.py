"""`python -m jaxloc.plots NAME FOLDER`: regenerate the figures of a finished sweep."""

import sys

from jaxloc.plots import main

if __name__ == "__main__":
    sys.exit(main())
