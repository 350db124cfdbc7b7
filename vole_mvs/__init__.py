"""vole-mvs: metric mesh and volume (mL) of a food item from an AR phone capture."""

import logging

__version__ = "0.1.0"

# A library's log records are for whoever configures logging; without this, Python's
# last-resort handler prints every warning on stderr, between the CLI's progress and its
# one-line error.
logging.getLogger(__name__).addHandler(logging.NullHandler())
