"""Command-line arguments of a planning query, shared by ``pdmp plan`` and ``pdmp request plan``:
``--start`` / ``--goal`` joint vectors, or ``--goal-pose`` (a frame pose, solved by IK on the
planning side) with ``--frame`` and its tolerances."""

from __future__ import annotations

import argparse

from pdmp.types import DEFAULT_ORIENTATION_TOLERANCE_RAD, DEFAULT_POSITION_TOLERANCE_M


def vector(s: str) -> list[float]:
    """``"0,-0.5,1"`` or ``"0 -0.5 1"`` -> floats (argparse type)."""
    try:
        return [float(x) for x in s.replace(",", " ").split()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{s!r} is not a list of numbers") from None


def add_query_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--start", type=vector, default=None,
                   help="start configuration, e.g. --start=0,-0.5,... (use '=' when it begins with '-'; "
                        "default: the scene's)")
    p.add_argument("--goal", type=vector, default=None, help="goal configuration (default: the scene's)")
    p.add_argument("--goal-pose", type=vector, default=None, metavar="X,Y,Z[,QX,QY,QZ,QW]",
                   help="goal as a pose of --frame in the robot's base frame (metres; quaternion x,y,z,w, "
                        "or none for any orientation) instead of --goal: the planner takes the collision-free "
                        "IK solutions (rrtc: any of them; other planners: the one nearest the start)")
    p.add_argument("--frame", default=None, help="frame of --goal-pose (default: the robot's end effector)")
    p.add_argument("--position-tolerance", type=float, default=None,
                   help=f"metres, for --goal-pose (default {DEFAULT_POSITION_TOLERANCE_M:g})")
    p.add_argument("--orientation-tolerance", type=float, default=None,
                   help=f"radians, for --goal-pose (default {DEFAULT_ORIENTATION_TOLERANCE_RAD:g})")


def pose_goal_from_args(args: argparse.Namespace):
    """The :class:`~pdmp.types.PoseGoal` of ``--goal-pose`` (None without it). Raises
    :class:`~pdmp.errors.ConfigurationError` with the reason (a bad length or tolerance, also
    ``--goal`` given as well)."""
    from pdmp.errors import ConfigurationError
    from pdmp.types import PoseGoal

    v = args.goal_pose
    pose_only = [f"--{n.replace('_', '-')}" for n in ("frame", "position_tolerance", "orientation_tolerance")
                 if getattr(args, n) is not None]
    if v is None:
        if pose_only:
            raise ConfigurationError(f"{', '.join(pose_only)}: only with --goal-pose")
        return None
    if args.goal is not None:
        raise ConfigurationError("--goal-pose: give --goal or --goal-pose, not both")
    if len(v) not in (3, 7):
        raise ConfigurationError(f"--goal-pose: expected 3 values (x, y, z) or 7 (and qx, qy, qz, qw), got {len(v)}")
    def given(value, default):
        return default if value is None else value

    return PoseGoal(v[:3], v[3:] if len(v) == 7 else None, frame=args.frame or "",
                    position_tolerance=given(args.position_tolerance, DEFAULT_POSITION_TOLERANCE_M),
                    orientation_tolerance=given(args.orientation_tolerance, DEFAULT_ORIENTATION_TOLERANCE_RAD))


def add_timing_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--timing", choices=("stop", "blend"), default=None,
                   help="also time the path (pdmp.trajectory): stop = jerk-limited, at rest at each waypoint, on the "
                        "checked segments; blend = through the waypoints (TOPP-RA on a spline, re-checked; falls back "
                        "to stop)")
    p.add_argument("--velocity-scale", type=float, default=1.0, help="with --timing: fraction of the URDF's velocity limits")
    p.add_argument("--acceleration-scale", type=float, default=1.0,
                   help="with --timing: fraction of the acceleration limits")


def timing_from_args(args: argparse.Namespace):
    """The :class:`~pdmp.trajectory.TimingConfig` of ``--timing`` (None without it); raises
    :class:`~pdmp.errors.ConfigurationError` for a bad scale."""
    from pdmp.trajectory import TimingConfig

    if args.timing is None:
        return None
    return TimingConfig(mode=args.timing, velocity_scale=args.velocity_scale, acceleration_scale=args.acceleration_scale)


def describe_trajectory(mode: str, duration: float, waypoints: int, peak: str, note: str) -> str:
    """One line on a timed path; ``peak`` says its top speed."""
    how = "at rest at each" if mode == "stop" else "through them"
    return f"trajectory ({mode}) {duration:.2f} s over {waypoints} waypoints ({how}), {peak}" + (f"; {note}" if note else "")


def query_options(args: argparse.Namespace):
    """``(goal_pose, timing)`` of the arguments (:func:`pose_goal_from_args`, :func:`timing_from_args`), or
    None after printing why they are refused (the caller exits 2)."""
    import sys

    from pdmp.errors import ConfigurationError

    try:
        return pose_goal_from_args(args), timing_from_args(args)
    except ConfigurationError as exc:
        print(f"pdmp: error: {exc}", file=sys.stderr)
        return None
