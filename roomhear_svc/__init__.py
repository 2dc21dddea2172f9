"""roomhear: a robot that maps a room by ear."""

__version__ = "0.1.0"
