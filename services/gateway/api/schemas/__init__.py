"""Request and response bodies of the HTTP gateway, named by role.

Requests reuse the bus messages' bounded types (`services/common/messages/`) and forbid unknown
fields, so that a typo is a 422 naming it rather than a silently ignored setting. Ids in paths and
bodies match `ID_PATTERN` (letters, digits, `_`, `.`, `-`; starting with a letter or digit), so an
id can never be a path such as `..` or `/etc`.

One module per group of routes, every name re-exported here: `common` (ids, the strict base),
`training`, `infer`, `models`, `robots`, `health`.
"""

from services.gateway.api.schemas.common import ID_PATTERN, PLOT_NAME_PATTERN, Id
from services.gateway.api.schemas.health import ErrorPublic, HealthPublic, ReadinessPublic
from services.gateway.api.schemas.infer import (
    TARGET_FORMS,
    InferBatchResponse,
    InferRequest,
    InferResponse,
)
from services.gateway.api.schemas.models import ModelListPublic, ModelPublic
from services.gateway.api.schemas.robots import (
    GoalChooseRequest,
    ObjectPlaceRequest,
    ObstacleIn,
    ObstacleListPublic,
    RobotLatencyPublic,
    RobotListPublic,
    RobotPublic,
    RobotStatePublic,
    SceneObjectPublic,
    StageLatency,
)
from services.gateway.api.schemas.training import (
    JobStatusName,
    LineDatasetIn,
    LocatorTrainIn,
    Planar2RSpecIn,
    PoseIn,
    SpatialTrainingIn,
    TrainJobList,
    TrainJobPublic,
    TrainRequest,
    UrdfSpecIn,
    WorkspaceDatasetIn,
)

__all__ = [
    "ID_PATTERN",
    "PLOT_NAME_PATTERN",
    "TARGET_FORMS",
    "ErrorPublic",
    "GoalChooseRequest",
    "HealthPublic",
    "Id",
    "InferBatchResponse",
    "InferRequest",
    "InferResponse",
    "JobStatusName",
    "LineDatasetIn",
    "LocatorTrainIn",
    "ModelListPublic",
    "ModelPublic",
    "ObjectPlaceRequest",
    "ObstacleIn",
    "ObstacleListPublic",
    "Planar2RSpecIn",
    "PoseIn",
    "ReadinessPublic",
    "RobotLatencyPublic",
    "RobotListPublic",
    "RobotPublic",
    "RobotStatePublic",
    "SceneObjectPublic",
    "SpatialTrainingIn",
    "StageLatency",
    "TrainJobList",
    "TrainJobPublic",
    "TrainRequest",
    "UrdfSpecIn",
    "WorkspaceDatasetIn",
]
