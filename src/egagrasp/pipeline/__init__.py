"""The robot pipeline: the grasp-and-place loop (:mod:`.loop`), the cell's configuration
(:mod:`.cell`), the factories that open cameras, robots, the simulated cell and the
predictor from command-line specs (:mod:`.factories`) and the HTTP service
(:mod:`.service`, ``create_app``; FastAPI imported only there).  The one grasp planner is
:mod:`egagrasp.plan`'s, re-exported here and in :mod:`.planner`.

The names below are imported when first used, so that importing a submodule (the CLI's
:mod:`.factories`) costs no numpy, OpenCV or torch.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

_EXPORTS = {"GraspLoop": ".loop", "summarise": ".loop", "LoopConfig": ".cell",
            "GraspPlanner": ".planner", "Plan": ".planner", "PlannedGrasp": ".planner"}

__all__ = ["GraspLoop", "GraspPlanner", "LoopConfig", "Plan", "PlannedGrasp", "summarise"]


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        value = getattr(import_module(_EXPORTS[name], __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *__all__])
