"""``python -m m3l.run`` with the test-only fake tasks registered (for subprocess tests)."""

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from fakes import register_fake_tasks

register_fake_tasks()

from m3l.run import main

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
