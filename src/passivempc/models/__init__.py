"""Example models: the paper's flexible-joint arm and a mass-spring-damper chain."""

from .mass_spring_damper import mass_spring_damper
from .robot import (
    NOMINAL_PARAMS,
    PAPER_SETTINGS,
    REAL_PARAMS,
    TARGET_ANGLES,
    flexible_joint_robot,
    paper_problem,
    robot_target,
)

__all__ = [
    "NOMINAL_PARAMS", "PAPER_SETTINGS", "REAL_PARAMS", "TARGET_ANGLES", "flexible_joint_robot",
    "mass_spring_damper", "paper_problem", "robot_target",
]
