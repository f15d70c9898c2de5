"""ks: kernelized synergies with visuo-tactile feedback for grasping non-rigid objects."""

__version__ = "0.1.0"
