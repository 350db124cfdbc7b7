"""vole-mvs: metric mesh and volume (mL) of a food item from an AR phone capture."""

__version__ = "0.1.0"
