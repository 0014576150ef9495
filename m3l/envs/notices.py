"""Silence the import-time notices of robosuite and gymnasium-robotics that no user can act on.

robosuite 1.5.2 logs five warnings when it is imported (no private macro file, in three lines;
robosuite_models and the mink IK controller not installed: robots and controllers we never use)
and one INFO line per env it builds (which controller JSON it loaded); gymnasium-robotics prints
a notice about the Adroit envs' reward change. Each is dropped by its exact text: anything else
either library says (a real warning, an error) still comes through. This must run before either
library is imported, so ``m3l.envs`` imports it first.
"""

from __future__ import annotations

import logging

ROBOSUITE_LOGGER = "robosuite_logs"  # robosuite.utils.log_utils.DefaultLogger's name
ROBOSUITE_NOTICES = (
    "No private macro file found!",
    "It is recommended to use a private macro file",
    "To setup, run: python ",
    "Could not import robosuite_models.",
    "Could not load the mink-based whole-body IK.",
    "Loading controller configuration from: ",
)
ADROIT_NOTICE_START = "AdroitHandRelocateDense-v1, AdroitHandHammerDense-v1, AdroitHandDoorDense-v1"


class DropNotices(logging.Filter):
    """Drops records whose message starts with one of ``prefixes``."""

    def __init__(self, prefixes: tuple[str, ...]) -> None:
        super().__init__()
        self.prefixes = prefixes

    def filter(self, record: logging.LogRecord) -> bool:
        return not record.getMessage().startswith(self.prefixes)


def silence() -> None:
    logger = logging.getLogger(ROBOSUITE_LOGGER)  # the very object robosuite configures later
    if not any(isinstance(f, DropNotices) for f in logger.filters):
        logger.addFilter(DropNotices(ROBOSUITE_NOTICES))
    try:  # gymnasium-robotics prints what farama_notifications lists for its version
        from farama_notifications import notifications
    except ImportError:
        return
    versions = notifications.get("gymnasium_robotics", {})
    for version in [v for v, text in versions.items() if text.startswith(ADROIT_NOTICE_START)]:
        del versions[version]
