"""``python -m m3l.report``: aggregate eval rows into tables, check the claims, draw the figures.

The stage lives in :mod:`m3l.figures.report`; this module is the command.
"""

import sys

from m3l.figures import report as _stage

if __name__ == "__main__":
    sys.exit(_stage.main())
