"""fgloc: visual cooperative localization of a slung magnetometer bird."""

__version__ = "0.1.0"
