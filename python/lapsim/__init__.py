"""lapsim: lap time simulation backed by logged data."""

__version__ = "0.1.0"
