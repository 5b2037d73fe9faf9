"""DA-GRD: tactile grasp recovery from a visual memory and an SE(2) belief.

Pure numpy/scipy; imports no device. The recovery loop (``dagrd.recovery``) runs any policy
(``dagrd.policies``) against any executor that can run probes and grasps.
"""

from .config import PlannerConfig
from .policies import POLICIES, make_policy
from .recovery import run_recovery
from .types import Grasp, HorizontalProbe, ProbeOutcome, VerticalProbe

__all__ = ["PlannerConfig", "POLICIES", "make_policy", "run_recovery", "Grasp", "HorizontalProbe",
           "VerticalProbe", "ProbeOutcome"]
