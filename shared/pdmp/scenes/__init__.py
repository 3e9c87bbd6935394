"""Scenes: the YAML scene format, built-in scenes and the MoveIt / MotionBenchMaker loader."""

from .model import Obstacle, Pose, Scene

__all__ = ["Obstacle", "Pose", "Scene"]
