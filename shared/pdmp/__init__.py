"""pdmp: Parallelised Diffeomorphic Sampling-based Motion Planning (Lai, Zhi, Hermans, Ramos, CoRL 2021).

The core library: robots, scenes, exact collision checking, batched differentiable kinematics,
the occupancy map, the diffeomorphic morph, the sample bucket and the planners. Pure library:
numpy / torch / pinocchio / coal / ompl; no transport (that lives in ``pdmp_services``).
"""

__version__ = "0.1.0"
