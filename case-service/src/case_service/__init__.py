"""Stereotax case service: imports imaging studies into de-identified cases."""

__version__ = "0.1.0"
