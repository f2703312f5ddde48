"""btfscan: adaptive acquisition of bidirectional texture functions."""

__version__ = "0.1.0"
