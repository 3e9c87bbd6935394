"""Scenes: the YAML scene format, built-in scenes and the MoveIt / MotionBenchMaker loader."""

from .builtin import BUILTIN_SCENES, builtin_obstacles, builtin_scene, get_scene
from .io import load_scene, save_scene, scene_from_dict, scene_to_dict
from .model import Obstacle, Pose, Scene
from .moveit import MoveItProblem, iter_problem_sets, load_moveit_problem, load_planning_scene

__all__ = [
    "BUILTIN_SCENES",
    "MoveItProblem",
    "Obstacle",
    "Pose",
    "Scene",
    "builtin_obstacles",
    "builtin_scene",
    "get_scene",
    "iter_problem_sets",
    "load_moveit_problem",
    "load_planning_scene",
    "load_scene",
    "save_scene",
    "scene_from_dict",
    "scene_to_dict",
]
