"""``python tests/with_fakes.py MODULE ARGS...``: ``python -m MODULE ARGS`` with the test-only fake
tasks registered first, so that subprocesses (Snakemake jobs) can run specs on them.

Executed with ``runpy.run_path`` (as the Snakefile's ``preload``) it only registers the tasks.
"""

import os
import runpy
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from fakes import register_fake_tasks  # noqa: E402

register_fake_tasks()

if __name__ == "__main__":
    module = sys.argv[1]
    sys.argv = [module, *sys.argv[2:]]
    runpy.run_module(module, run_name="__main__", alter_sys=True)
