"""The one grasp planner, as the pipeline names it: ``egagrasp.pipeline.GraspPlanner``.

It lives in :mod:`egagrasp.plan` (below :mod:`egagrasp.sim` and :mod:`egagrasp.hardware`,
so that the simulator's policies can be planners too and the simulated benchmark, ``run``,
``serve`` and ``predict`` plan with the same object); this module re-exports it for the
pipeline's users.  See docs/architecture.md, "Layers".
"""

from __future__ import annotations

from egagrasp.plan import (
    SUPPORT_CHECK_RESOLUTION,
    GraspPlanner,
    Plan,
    PlannedGrasp,
    Proposal,
    no_grasp_reason,
)

__all__ = ["SUPPORT_CHECK_RESOLUTION", "GraspPlanner", "Plan", "PlannedGrasp", "Proposal",
           "no_grasp_reason"]
