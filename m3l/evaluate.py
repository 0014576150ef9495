"""``python -m m3l.evaluate``: evaluate runs' checkpoints into eval rows.

The stage lives in :mod:`m3l.evaluation.evaluate`; this module is the command.
"""

import sys

from m3l.evaluation import evaluate as _stage

if __name__ == "__main__":
    sys.exit(_stage.main())
