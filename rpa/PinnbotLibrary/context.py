"""What the components of the library share: one client of the gateway and one record of the run,
held by a `LibraryContext` that the library hands to each component (SeleniumLibrary's `ContextAware`
pattern). Nothing is shared through class attributes: two library instances share nothing."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from .client import GatewayClient


@dataclass
class RunRecord:
    """What this run did, for `Write Summary`."""

    started: float = field(default_factory=time.time)
    job: dict | None = None
    training: dict | None = None
    """The training request as sent."""
    training_seconds: float | None = None
    held_out: dict | None = None
    """A URDF arm's model on the arm's own held-out poses (`Model Should Solve Held Out Poses`)."""
    deployed_model: str | None = None
    placements: list[dict] = field(default_factory=list)
    latency: dict[str, dict[str, float]] | None = None
    plots: list[str] = field(default_factory=list)
    """Files this run saved (training plots fetched from the gateway, charts)."""
    objects: dict[str, list[float]] = field(default_factory=dict)
    """Where each object this run placed is (world, m)."""
    route_waypoints: set[tuple[float, float]] = field(default_factory=set)
    waypoint_objects: set[str] = field(default_factory=set)
    """Objects placed as waypoints of a route rather than as the user's positions."""


class LibraryContext:
    """The client and the run record of one library instance."""

    def __init__(self, client: GatewayClient) -> None:
        self.client = client
        self.run = RunRecord()


class Component:
    """Base of the keyword components: the context's client and run, as instance attributes
    (`_api`: the `pinnbot_client.Client` itself, called within `self._gateway.errors()`)."""

    def __init__(self, ctx: LibraryContext) -> None:
        self.ctx = ctx
        self._gateway = ctx.client
        self._api = ctx.client.api
        self._run = ctx.run
