"""One shape for both arm families: what the pinn node asks of a model and of its solver.

A model (`PinnIK` for the planar 2R arm, `SpatialPinn` for a URDF arm) has a `kind`, by which
`serving.solver_for` builds its solver; a solver has the same `kind` and a `solve`. The node
dispatches on `kind`, so a request for the other family's targets is refused by name, not by
probing for methods. The registry reads and writes both through `services.pinn.checkpoint`
(safetensors + sha256 + shape checks), each family in its own `model.json` format (`LOADERS`).

Named `family` (it was `models.py`, one letter from the planar family's `model.py`): it holds what
the families (`services.pinn.planar`, `services.pinn.spatial`) share, not a model. It imports
nothing of either family, so that both can build on it.
"""

from __future__ import annotations

from typing import Protocol, get_args, runtime_checkable

from services.common.messages import SolutionCost

PLANAR = "planar"
SPATIAL = "spatial"
PLANAR_ARM = "planar2r"
"""The arm name (`PINNBOT_ARM`) of the planar family; every other name is a bundled URDF arm."""

COSTS: tuple[str, ...] = get_args(SolutionCost)
"""How several solutions of one target may be ranked (`IKRequest.cost`), in both families."""
DISTINCT_RAD = 0.2
"""Two solutions are one when no revolute joint differs by more than this (11°): a redundant arm
has a continuum of solutions per pose, and without a grain they would all count as distinct."""
DISTINCT_M = 0.02
"""The same grain for prismatic joints (m)."""


@runtime_checkable
class ArmSolver(Protocol):
    kind: str
    model_id: str

    def solve(self, *args, **kwargs): ...


@runtime_checkable
class ArmModel(Protocol):
    kind: str
    model_id: str | None


def arm_kind(arm: str) -> str:
    """PLANAR for the planar arm's name, SPATIAL for a URDF arm's."""
    return PLANAR if arm == PLANAR_ARM else SPATIAL


def arm_of_spec(spec) -> str:
    """The arm name of a robot spec (`Planar2RSpec` or `UrdfSpec`)."""
    return spec.name if spec.kind == "urdf" else PLANAR_ARM
