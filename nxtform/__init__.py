"""nxtform: vector-field formation control of LEGO NXT robots from an overhead camera."""

__version__ = "0.1.0"
