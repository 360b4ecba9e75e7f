"""Multilevel cycles: coarse moves of whole smooth bumps of nodes with the node kernel's
exact step (docs/design.md section 7).

* :mod:`.hierarchy`: the coarse levels, built once per topology;
* :mod:`.coarse`: the coarse updates and the coarse sweep of one level;
* :mod:`.schedule`: which levels a cycle visits.
"""

from .coarse import coarse_scratch, coarse_sweep
from .hierarchy import Hierarchy, Level, build_hierarchy
from .schedule import LevelSchedule

__all__ = ["Hierarchy", "Level", "LevelSchedule", "build_hierarchy", "coarse_scratch", "coarse_sweep"]
