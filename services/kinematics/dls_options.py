"""What a damped-least-squares solve is asked (`DLSOptions`) and what it answers (`IKSolution`,
`BatchIKSolution`), as plain data.

Apart from `spatial_ik` because the options are also the compiled kernel's input
(`ik_kernel.option_vector`) and the results what the PINN's solvers hand on: neither needs the
solver to read them. `spatial_ik` imports them, so `from services.kinematics.spatial_ik import
DLSOptions` keeps working.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class DLSOptions:
    tol_position: float = 1e-5  # m
    tol_orientation: float = 1e-5  # rad
    position_only: bool = False
    # The aim: the position and the tool's z axis along the target's, the rotation about that
    # axis free (5 constraints: what a 5-joint arm can meet, e.g. a tool camera looking straight
    # down at a point). Overrides position_only's three rows.
    aim: bool = False
    max_iterations: int = 40  # Jacobian evaluations per attempt
    damping: float = 1e-2  # initial λ (added to the diagonal of J Jᵀ, m² / rad²)
    damping_min: float = 1e-12
    damping_max: float = 1e2  # past this the attempt has stalled
    damping_up: float = 5.0
    damping_down: float = 0.1
    # An attempt whose squared error has not fallen below stall_ratio × what it was stall_window
    # Jacobian evaluations ago has settled in a local minimum (typically against a joint limit):
    # a restart from another seed is cheaper than crawling on.
    stall_window: int = 8
    stall_ratio: float = 0.5
    # On the first such stall (or λ past damping_max) λ is reset to `damping` and the attempt goes
    # on from where it is: a λ grown large while crawling along a limit is often all that holds it.
    stall_resets: int = 1
    max_step: float = 1.0  # rad (m for prismatic joints): longer steps are scaled down to this

    def __post_init__(self) -> None:
        for name in ("tol_position", "tol_orientation", "damping", "damping_min", "damping_max"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be positive and finite, got {value!r}")
        if self.max_iterations < 1:
            raise ValueError(f"max_iterations must be ≥ 1, got {self.max_iterations!r}")
        if not (self.damping_up > 1 and 0 < self.damping_down < 1):
            raise ValueError("damping_up must be > 1 and damping_down in (0, 1)")


@dataclass
class IKSolution:
    q: np.ndarray  # (dof,), within the joint limits
    ok: bool  # errors within tolerance
    position_error: float  # m
    orientation_error: float  # rad, measured (also when solving for position only)
    iterations: int  # Jacobian evaluations over all attempts
    attempts: int  # seeds and restarts tried


@dataclass
class BatchIKSolution:
    q: np.ndarray  # (N, dof)
    ok: np.ndarray  # (N,) bool
    position_error: np.ndarray  # (N,)
    orientation_error: np.ndarray  # (N,)
    attempts: np.ndarray  # (N,) int
    iterations: int = 0  # Jacobian evaluations over all attempts
    stats: dict = field(default_factory=dict)

    @property
    def solve_rate(self) -> float:
        return float(np.mean(self.ok)) if len(self.ok) else 0.0
