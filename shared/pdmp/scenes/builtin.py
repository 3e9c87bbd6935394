"""Built-in scenes modelled on the paper's experiments, for every built-in robot.

All geometry is in the robot's base frame (x forward, z up), built from boxes and cylinders and
placed per robot by a reach scale ``s`` (metres of the Panda's layout times ``s``) and a table
height ``z``. Each robot stands on a large table whose top is 1.5 cm below its base link, so no
obstacle touches the base (the checker would otherwise have to ignore that pair).

- ``divider``: a 1.3 m divider wall along the robot's y = 0 plane across a cluttered table, open
  only in a 0.24-0.44 m gap around the base; the query reaches from a slot between objects on one side
  to the mirrored slot on the other (the arm has to gather close to the base axis to pass).
- ``cupboard``: a cupboard with three compartments in front of the robot; move the hand from
  deep inside the bottom compartment to deep inside the middle one (Panda; the others nearer the
  front, between the objects stored there).
- ``lab``: pick low between the objects of a cluttered table on the left, place deep in the bottom
  compartment of a cluttered shelf on the right, under the board above (the narrow passage).

Every (scene, robot) pair carries a default start and goal: both collision free and the straight
joint-space segment between them in collision. They were found offline: IK (scipy least squares on
pinocchio FK) to pre-grasp poses with random restarts, the exact checker, and OMPL's RRT-Connect
(uniform sampling, default range) as the measure of hardness; among the colliding pairs the
hardest one that RRT-Connect still solved within 10 s in every run was kept. The values are
hard-coded in ``QUERIES`` with the measured RRT-Connect effort beside each (tree states, checks,
seconds; 2 shared CPU cores, so the seconds are noisy). ``scripts/find_queries.py`` reproduces the
search (``search SCENE ROBOT``) and the measurement (``measure``).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from ..errors import SceneError
from .model import Obstacle, Pose, Scene

BUILTIN_SCENES = ("divider", "cupboard", "lab")
_ROBOT_ALIASES = {"kinova": "jaco", "j2s6s200": "jaco"}

# Per robot: reach scale of the layout and height of the mounting table's top (m, base frame). The
# robot stands on a large table whose top is 1.5 cm below the base link (never touching it).
LAYOUT = {
    "panda": {"s": 1.0, "z": -0.015},
    "ur5": {"s": 1.0, "z": -0.015},
    "jaco": {"s": 1.0, "z": -0.015},
}
# Per (scene, robot) layout changes where a robot's build needs them: the divider opening (half
# width ``gap``) is as narrow as each arm still passes through (tuned with RRT-Connect: narrower
# and it no longer solves within 15 s); the Jaco reaches the low cupboard better closer in, and
# the cupboard and lab scenes get extra clutter (``dense``) flanking the pick and place poses
# for the slimmer arms that found them too easy (the Panda's wide hand no longer fits); the lab
# shelf also gets a can just inside its opening (``entrance_clutter``) for the Panda and the Jaco,
# and for the UR5 a taller bottom compartment (``bottom_h``): its bulky forearm does not fit deep
# under the 0.30 m board from a base at table height (pairs there were easy or unsolvable).
OVERRIDES: dict[tuple[str, str], dict[str, float]] = {
    ("divider", "panda"): {"gap": 0.13, "gap_back": 0.17},  # the Panda's base reaches x = -0.154
    ("divider", "ur5"): {"gap": 0.22},
    ("divider", "jaco"): {"gap": 0.12},
    ("cupboard", "jaco"): {"s": 0.9, "dense": True},
    ("cupboard", "ur5"): {"dense": True},
    ("lab", "jaco"): {"dense": True, "entrance_clutter": True},
    ("lab", "panda"): {"pick_clutter": True, "entrance_clutter": True},
    ("lab", "ur5"): {"bottom_h": 0.36},
}
_TABLE_T = 0.05


def _box(name: str, size, center, quat=(0.0, 0.0, 0.0, 1.0)) -> Obstacle:
    return Obstacle(name, "box", tuple(round(float(v), 9) for v in size), Pose(tuple(round(float(v), 9) for v in center), quat))


def _cyl(name: str, radius: float, length: float, center) -> Obstacle:
    return Obstacle(name, "cylinder", (float(radius), float(length)), Pose(tuple(round(float(v), 9) for v in center)))


def _table(s: float, z: float, name: str = "table") -> Obstacle:
    """The table the robot stands on: x -0.60..1.05, y +-0.95, top at ``z``."""
    return _box(name, (1.65 * s, 1.90 * s, _TABLE_T), (0.225 * s, 0.0, z - _TABLE_T / 2))


def divider_obstacles(
    s: float = 1.0, z: float = -0.015, gap: float = 0.16, gap_back: float | None = None
) -> tuple[Obstacle, ...]:
    """A 1.3 m high divider along y = 0 across the whole table, open only around the robot.

    The divider runs x -0.60..-gap_back (behind; ``gap_back`` defaults to ``gap`` and clears the
    base link) and gap..1.05 (in front), too high to reach over and
    too long to reach around; the only way from one side to the other is through the opening of
    ``2 gap`` (0.24-0.44 m, per robot) around the base axis, with the arm gathered close to it (a narrow
    passage). The default
    query reaches into a slot between objects on one side and into the mirrored slot on the other.
    """
    gb = gap if gap_back is None else gap_back
    obs = [
        _table(s, z),
        _box("divider", (1.05 * s - gap, 0.04, 1.30), (0.5 * (1.05 * s + gap), 0.0, z + 0.65)),
        _box("divider_back", (0.60 * s - gb, 0.04, 1.30), (-0.5 * (0.60 * s + gb), 0.0, z + 0.65)),
    ]
    for side, sy in (("left", 1.0), ("right", -1.0)):
        obs += [
            _cyl(f"bottle_{side}", 0.04, 0.28, (0.46 * s, sy * 0.30 * s, z + 0.14)),
            _box(f"box_{side}", (0.08, 0.16, 0.24), (0.74 * s, sy * 0.30 * s, z + 0.12)),
            _box(f"books_{side}", (0.30, 0.06, 0.30), (0.60 * s, sy * 0.48 * s, z + 0.15)),
            _cyl(f"can_{side}", 0.035, 0.14, (0.86 * s, sy * 0.16 * s, z + 0.07)),
        ]
    return tuple(obs)


def cupboard_obstacles(s: float = 1.0, z: float = -0.015, dense: bool = False) -> tuple[Obstacle, ...]:
    """Open-front cupboard on the table, x 0.45-0.85, y +-0.40, compartments 0.30 m high.

    Boards at z + 0.30 and 0.60, top at 0.90, the table is the floor; objects in the bottom and
    middle compartments. The query moves the hand from the bottom compartment into the middle one.
    """
    x0, x1 = 0.45 * s, 0.85 * s
    xc, depth = 0.5 * (x0 + x1), x1 - x0
    w, t = 0.80 * s, 0.03
    h = 0.90
    obs = [
        _table(s, z),
        _box("back", (t, w + 2 * t, h), (x1 + t / 2, 0.0, z + h / 2)),
        _box("side_left", (depth, t, h), (xc, w / 2 + t / 2, z + h / 2)),
        _box("side_right", (depth, t, h), (xc, -w / 2 - t / 2, z + h / 2)),
        _box("top", (depth, w + 2 * t, t), (xc, 0.0, z + h + t / 2)),
    ]
    for k, zs in enumerate((0.30, 0.60)):
        obs.append(_box(f"shelf{k + 1}", (depth, w, t), (xc, 0.0, z + zs - t / 2)))
    obs += [
        _cyl("jar_bottom", 0.04, 0.16, (x0 + 0.22 * s, 0.22 * s, z + 0.08)),
        _box("box_bottom", (0.12, 0.10, 0.12), (x0 + 0.25 * s, -0.24 * s, z + 0.06)),
        _cyl("jar_middle", 0.04, 0.18, (x0 + 0.24 * s, -0.20 * s, z + 0.30 + 0.09)),
        _box("box_middle", (0.10, 0.12, 0.14), (x0 + 0.26 * s, 0.24 * s, z + 0.30 + 0.07)),
    ]
    if dense:  # a 0.2 m slot around y = 0 in the bottom and middle compartments
        for k, zc in ((0, 0.0), (1, 0.30)):
            obs += [
                _cyl(f"can{k}_left", 0.035, 0.20, (x0 + 0.12 * s, 0.14 * s, z + zc + 0.10)),
                _cyl(f"can{k}_right", 0.035, 0.20, (x0 + 0.12 * s, -0.14 * s, z + zc + 0.10)),
            ]
    return tuple(obs)


def lab_obstacles(
    s: float = 1.0, z: float = -0.015, dense: bool = False, pick_clutter: bool = False,
    entrance_clutter: bool = False, bottom_h: float = 0.30,
) -> tuple[Obstacle, ...]:
    """Clutter on the table front-left; a shelf front-right (x 0.25-0.75, y -0.85..-0.45) open to +y.

    The query picks low between the objects on the left and places deep in the bottom compartment
    of the shelf (its board at ``bottom_h``, 0.30 m, 0.36 m for the UR5; the table is its floor, the
    board above is the narrow passage; the second board stays at 0.60 m, the top at 0.90 m),
    between the objects stored there. ``dense`` adds objects flanking both the pick and the place
    positions; ``pick_clutter`` only those around the pick (for the Panda, whose wide hand no
    longer fits between the flanking shelf objects); ``entrance_clutter`` a can just inside the
    shelf's opening, on the far side, which the hand has to pass close by.
    """
    obs = [
        _table(s, z),
        _cyl("mug", 0.045, 0.10, (0.45 * s, 0.36 * s, z + 0.05)),
        _box("cereal", (0.06, 0.18, 0.26), (0.66 * s, 0.45 * s, z + 0.13)),
        _cyl("flask", 0.05, 0.22, (0.40 * s, 0.58 * s, z + 0.11)),
        _box("tray", (0.16, 0.12, 0.06), (0.62 * s, 0.70 * s, z + 0.03)),
        _cyl("bottle", 0.035, 0.30, (0.78 * s, 0.25 * s, z + 0.15)),
    ]
    t = 0.03
    x0, x1, y0, y1 = 0.25 * s, 0.75 * s, -0.85 * s, -0.45 * s
    xc, yc, wx, dy = 0.5 * (x0 + x1), 0.5 * (y0 + y1), x1 - x0, y1 - y0
    h = 0.90
    obs += [
        _box("shelf_back", (wx + 2 * t, t, h), (xc, y0 - t / 2, z + h / 2)),
        _box("shelf_side_near", (t, dy, h), (x0 - t / 2, yc, z + h / 2)),
        _box("shelf_side_far", (t, dy, h), (x1 + t / 2, yc, z + h / 2)),
        _box("shelf_top", (wx + 2 * t, dy, t), (xc, yc, z + h + t / 2)),
    ]
    for k, zs in enumerate((bottom_h, 0.60)):
        obs.append(_box(f"shelf_board{k + 1}", (wx, dy, t), (xc, yc, z + zs - t / 2)))
    obs += [
        _cyl("shelf_bottle", 0.035, 0.20, (x0 + 0.08 * s, yc - 0.06 * s, z + 0.10)),
        _box("shelf_box", (0.10, 0.12, 0.14), (x1 - 0.09 * s, yc - 0.06 * s, z + 0.07)),
        _cyl("shelf_jar", 0.04, 0.16, (xc, yc - 0.08 * s, z + bottom_h + 0.08)),
    ]
    if dense or pick_clutter:  # objects flanking the pick (0.55, 0.56)
        obs += [
            _cyl("jar", 0.035, 0.20, (0.46 * s, 0.45 * s, z + 0.10)),
            _cyl("can", 0.035, 0.16, (0.52 * s, 0.70 * s, z + 0.08)),
        ]
    if dense:  # and the place (0.50, -0.62) position
        obs += [
            _cyl("shelf_can_near", 0.035, 0.20, (0.37 * s, -0.62 * s, z + 0.10)),
            _cyl("shelf_can_far", 0.035, 0.20, (0.63 * s, -0.62 * s, z + 0.10)),
        ]
    if entrance_clutter:
        obs += [
            _cyl("shelf_can_entrance", 0.035, 0.18, (0.66 * s, -0.52 * s, z + 0.09)),
        ]
    return tuple(obs)


_BUILDERS = {"divider": divider_obstacles, "cupboard": cupboard_obstacles, "lab": lab_obstacles}
_DESCRIPTIONS = {
    "divider": "a large divider wall on a cluttered table; reach from one side to the other",
    "cupboard": "move from the bottom compartment of a cupboard into the middle one",
    "lab": "pick from a cluttered table, place at the bottom of a cluttered shelf",
}
_WORKSPACE = ((-1.0, -1.0, -0.3), (1.2, 1.0, 1.3))

# (scene, robot) -> (start, goal), planning joints; found offline (see the module docstring).
QUERIES: dict[tuple[str, str], tuple[tuple[float, ...], tuple[float, ...]]] = {
    # OMPL RRT-Connect, uniform, 3 runs (3 solved): 68/102/43 tree states, 3929/5677/2533 checks, 0.34/0.45/0.15 s
    ("divider", "panda"): (
        (-1.6968, -1.3768, 1.5987, -1.6372, 1.3789, 1.6109, -2.542),
        (-1.1769, 0.7271, 0.877, -1.6994, -0.64, 2.1145, -2.4336),
    ),
    # OMPL RRT-Connect, uniform, 3 runs (3 solved): 105/112/145 tree states, 15586/15914/18838 checks, 1.09/1.25/1.91 s
    ("divider", "ur5"): (
        (-5.9975, -0.1675, -0.3893, 2.1276, 1.5708, 5.8242),
        (2.8414, -3.0704, 0.4875, 1.0121, 4.7124, 3.089),
    ),
    # OMPL RRT-Connect, uniform, 3 runs (3 solved): 22/1874/972 tree states, 1324/78134/44571 checks, 0.10/3.36/2.57 s
    ("divider", "jaco"): (
        (-2.391, 4.7474, 3.517, 1.6791, 5.0085, 1.9274),
        (-0.8563, 3.9139, 1.3283, -2.3934, 4.285, -0.3672),
    ),
    # hand deep in the bottom compartment (x 0.70) to deep in the middle one; OMPL RRT-Connect, uniform,
    # 5 runs (5 solved): 198/339/1285/1301/488 tree states, 13229/23734/55237/59727/33037 checks,
    # 1.33/0.85/2.01/2.60/1.13 s (median 488 states, 1.33 s)
    ("cupboard", "panda"): (
        (-1.0504, 1.6691, 1.2557, -1.5863, 2.5855, 2.5015, 2.8958),
        (-1.0118, 1.4013, 1.5959, -1.48, -2.8973, 2.6664, 2.2689),
    ),
    # OMPL RRT-Connect, uniform, 3 runs (3 solved): 184/242/102 tree states, 20324/25783/14640 checks, 1.63/1.95/0.87 s
    ("cupboard", "ur5"): (
        (-0.1108, -0.7453, 1.7313, -4.1275, -1.46, -6.2794),
        (3.2524, -1.9561, -1.5305, 0.345, 1.46, -3.9445),
    ),
    # OMPL RRT-Connect, uniform, 3 runs (3 solved): 67/79/220 tree states, 4853/4391/11533 checks, 0.22/0.30/0.82 s
    ("cupboard", "jaco"): (
        (1.5353, 1.9518, 5.4361, 3.1039, 1.2283, 0.7147),
        (1.6896, 2.923, 5.3296, 0.1596, 3.9837, -1.3341),
    ),
    # pick low among the table clutter, place deep in the bottom shelf (hand at y -0.64, past the entrance
    # can); OMPL RRT-Connect, uniform, 5 runs (5 solved): 1166/153/172/592/426 tree states,
    # 47837/7979/8816/26951/19692 checks, 1.26/0.43/0.65/1.71/1.63 s (median 426 states, 1.26 s)
    ("lab", "panda"): (
        (-2.5764, -1.038, -2.7666, -1.1483, -0.3791, 2.1209, 1.7533),
        (-0.4482, 1.623, -1.1601, -0.8568, -1.0704, 2.6929, 0.099),
    ),
    # bottom compartment 0.33 m high (``bottom_h`` 0.36); pick low between the table objects (hand at
    # (0.55, 0.56, 0.16)), place deep in the bottom shelf (hand at (0.48, -0.63, 0.13)); OMPL RRT-Connect,
    # uniform, 5 runs (5 solved): 256/228/303/102/18 tree states, 27539/26515/32057/12795/2321 checks,
    # 1.07/0.83/1.19/0.50/0.14 s (median 228 states, 0.83 s). Under the others' 0.30 m board the
    # UR5's forearm barely enters: the pairs found there were easy (5-19 states) or unsolved in 10 s.
    ("lab", "ur5"): (
        (0.6549, -0.7446, 1.0821, 4.3749, 4.7124, -1.6542),
        (5.2816, -0.6212, 0.9237, 5.9807, -4.1432, 6.2194),
    ),
    # place deep in the bottom shelf (hand at y -0.67) between the flanking cans, past the entrance can;
    # OMPL RRT-Connect, uniform, 5 runs (5 solved): 319/369/366/960/394 tree states,
    # 17135/18898/19458/44679/21009 checks, 0.74/0.71/0.81/2.50/1.55 s (median 369 states, 0.81 s)
    ("lab", "jaco"): (
        (1.0977, 1.7524, 3.8807, -1.6835, 1.7493, 2.1384),
        (2.2576, 0.9323, 2.2301, 1.3533, 2.2276, -2.6692),
    ),
}


def _canonical_robot(robot_name: str) -> str:
    from ..robots import BUILTIN_ROBOTS

    key = _ROBOT_ALIASES.get(robot_name, robot_name)
    if key not in BUILTIN_ROBOTS:
        raise SceneError(
            f"built-in scenes exist for robots {', '.join(BUILTIN_ROBOTS)}; got {robot_name!r}"
        )
    return key


def builtin_obstacles(name: str, robot_name: str = "panda") -> tuple[Obstacle, ...]:
    """The obstacles of built-in scene ``name`` laid out for ``robot_name``."""
    if name not in _BUILDERS:
        raise SceneError(f"unknown built-in scene {name!r}; choices: {', '.join(BUILTIN_SCENES)}")
    robot = _canonical_robot(robot_name)
    kw = {**LAYOUT[robot], **OVERRIDES.get((name, robot), {})}
    return _BUILDERS[name](**kw)


def builtin_scene(name: str, robot_name: str = "panda") -> Scene:
    """Built-in scene ``name`` for ``robot_name`` with its default start and goal set."""
    obstacles = builtin_obstacles(name, robot_name)
    robot = _canonical_robot(robot_name)
    scene = Scene(name, obstacles, _WORKSPACE, robot=robot, description=_DESCRIPTIONS[name])
    q = QUERIES.get((name, robot))
    if q is not None:
        scene = replace(scene, start=tuple(q[0]), goal=tuple(q[1]))
    return scene


def get_scene(name_or_path: str | Path, robot_name: str = "panda") -> Scene:
    """A built-in scene by name, or a pdmp YAML scene file by path (its query for ``robot_name``)."""
    key = str(name_or_path)
    if key in _BUILDERS:
        return builtin_scene(key, robot_name)
    p = Path(key)
    if p.suffix.lower() in (".yaml", ".yml") or p.exists():
        from .io import load_scene

        if not p.is_file():
            raise SceneError(f"scene file not found: {p}")
        return load_scene(p, _ROBOT_ALIASES.get(robot_name, robot_name))
    raise SceneError(
        f"unknown scene {key!r}: not a built-in scene ({', '.join(BUILTIN_SCENES)}) nor a YAML file"
    )
