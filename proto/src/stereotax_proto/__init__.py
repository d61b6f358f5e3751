"""Contracts shared by the Stereotax services."""
