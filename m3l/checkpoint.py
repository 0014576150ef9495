"""``python -m m3l.checkpoint``: rewrite legacy checkpoints you trust in the safe format.

The stage lives in :mod:`m3l.runs.checkpoint`; this module is the command.
"""

import sys

from m3l.runs import checkpoint as _stage

if __name__ == "__main__":
    sys.exit(_stage.main())
