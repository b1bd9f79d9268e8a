"""pinnbot-client: the pinnbot HTTP gateway from Python.

import numpy as np
from pinnbot_client import Client

with Client("http://127.0.0.1:8080", token="...") as client:
    result = client.infer(np.array([[0.5, 0.3], [0.2, 0.6]]))
    result.joint_positions  # (2, 2) rad
    result.reachable        # (2,) bool
"""

from pinnbot_client.client import (
    ARROW_MIN_ROWS,
    MAX_ARROW_ROWS,
    MAX_BATCH,
    MAX_BODY_BYTES,
    Client,
    __version__,
)
from pinnbot_client.errors import (
    ApiError,
    BadGateway,
    BadRequest,
    Conflict,
    JobFailed,
    JobTimeout,
    NotFound,
    NotReady,
    PayloadTooLarge,
    PinnbotError,
    RequestTimeout,
    ServiceUnavailable,
    TooManyJobs,
    TransportError,
    Unauthorized,
    ValidationError,
)
from pinnbot_client.results import (
    IKResult,
    Job,
    Latency,
    Model,
    Models,
    Obstacle,
    Readiness,
    Robot,
    SceneObject,
)

__all__ = [
    "ARROW_MIN_ROWS",
    "MAX_ARROW_ROWS",
    "MAX_BATCH",
    "MAX_BODY_BYTES",
    "ApiError",
    "BadGateway",
    "BadRequest",
    "Client",
    "Conflict",
    "IKResult",
    "Job",
    "JobFailed",
    "JobTimeout",
    "Latency",
    "Model",
    "Models",
    "NotFound",
    "NotReady",
    "Obstacle",
    "PayloadTooLarge",
    "PinnbotError",
    "Readiness",
    "RequestTimeout",
    "Robot",
    "SceneObject",
    "ServiceUnavailable",
    "TooManyJobs",
    "TransportError",
    "Unauthorized",
    "ValidationError",
    "__version__",
]
