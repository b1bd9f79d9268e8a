"""The spatial family: a PINN of IK seeds for any serial URDF arm, and the hybrid solve it feeds.

- `model`: the global network (`SpatialPinn`: K heads of joint seeds for a target pose, and a
  score per head) and its single-pose numpy pass (`NumpySeeder`);
- `local`: the local mode (`LocalPinn`: current joints + a nearby pose → joints) and its training;
- `training`: the global network's self-supervised training with the FK physics loss
  (`train_spatial`, then the local mode) and its measures;
- `storage`: a model's folder on disk (`save_spatial` / `load_spatial`, format
  `pinnbot-spatial-pinn/1`);
- `solver`: the serving path (`SpatialSolver`: the networks' seeds refined by damped least squares
  within the joint limits);
- `net_kernel`: the networks' single-pose passes compiled with numba;
- `pose_ik`: `Pose` messages in, joints and errors out (what the pinn node serves);
- `plots`: the training loss figure.
"""

from services.pinn.spatial.local import (
    LOCAL_MOVE_M,
    LOCAL_TURN_RAD,
    LocalPinn,
    LocalTrainConfig,
    in_local_domain,
    local_problems,
    train_local,
)
from services.pinn.spatial.model import (
    ARM_FRAME_INPUTS,
    NumpySeeder,
    SpatialPinn,
    arm_frame_inputs,
    chain_reach,
    shoulder_point,
)
from services.pinn.spatial.plots import spatial_loss_png, training_plots
from services.pinn.spatial.pose_ik import SINGLE_POSE_LIMIT, PoseRequestError, solve_poses
from services.pinn.spatial.solver import LocalSeeder, SpatialSolver
from services.pinn.spatial.storage import FORMAT, chain_fingerprint, load_spatial, save_spatial
from services.pinn.spatial.training import (
    SpatialTrainConfig,
    SpatialTrainResult,
    evaluate_seeds,
    evaluate_two_stage,
    pose_loss,
    sample_poses,
    spatial_training_config,
    train_spatial,
    wta_loss,
)

__all__ = [
    "ARM_FRAME_INPUTS",
    "FORMAT",
    "LOCAL_MOVE_M",
    "LOCAL_TURN_RAD",
    "SINGLE_POSE_LIMIT",
    "LocalPinn",
    "LocalSeeder",
    "LocalTrainConfig",
    "NumpySeeder",
    "PoseRequestError",
    "SpatialPinn",
    "SpatialSolver",
    "SpatialTrainConfig",
    "SpatialTrainResult",
    "arm_frame_inputs",
    "chain_fingerprint",
    "chain_reach",
    "evaluate_seeds",
    "evaluate_two_stage",
    "in_local_domain",
    "load_spatial",
    "local_problems",
    "pose_loss",
    "sample_poses",
    "save_spatial",
    "shoulder_point",
    "solve_poses",
    "spatial_loss_png",
    "spatial_training_config",
    "train_local",
    "train_spatial",
    "training_plots",
    "wta_loss",
]
