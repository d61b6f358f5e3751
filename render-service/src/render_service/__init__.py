"""Stereotax render service: scenes of CT, MRI and iEEG drawn on the GPU (or Mesa llvmpipe)."""

__version__ = "0.1.0"
