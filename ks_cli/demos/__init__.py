"""Teleoperation demonstrations: the domain model, the readers (CSV, ROS bags, robomimic HDF5,
LeRobot), resampling and the ingest pipeline (``ks ingest``)."""

from ks_cli.demos.model import PHASE_NAMES, Demonstration

__all__ = ["Demonstration", "PHASE_NAMES"]
