"""The bus settings every service shares. Each service's `config.py` subclasses `ServiceSettings`
with its own env prefix; the Zenoh fields keep one name everywhere (`PINNBOT_ZENOH_*`), so that
docker-compose and the embedded launcher set the bus once for all services.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import AliasChoices, Field, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"


def env_alias(prefix: str, name: str, *shared: str) -> AliasChoices:
    """The env names a field reads: the service's own (`<prefix><NAME>`), then the shared ones.

    Only `PINNBOT_`-prefixed names: a stray `HTTP_PORT` or `DATA_DIR` in a shell must not
    reconfigure a service. Code and tests still pass the field name (`populate_by_name`).
    """
    return AliasChoices(f"{prefix}{name.upper()}", *shared)


def split_commas(value: object) -> object:
    """A list setting from the environment is comma-separated (`arm0,arm1`); other values pass."""
    if isinstance(value, str):
        return [part.strip() for part in value.split(",") if part.strip()]
    return value


def _zenoh(name: str) -> AliasChoices:
    return env_alias("PINNBOT_", name)


class ServiceSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="PINNBOT_", extra="ignore", populate_by_name=True)

    zenoh_mode: Literal["client", "peer", "router"] = Field(
        "client", validation_alias=_zenoh("zenoh_mode")
    )
    zenoh_connect: Annotated[list[str], NoDecode] = Field(
        default_factory=lambda: [DEFAULT_ROUTER], validation_alias=_zenoh("zenoh_connect")
    )
    """Endpoints to connect to, comma-separated in the environment."""
    zenoh_listen: Annotated[list[str], NoDecode] = Field(
        default_factory=list, validation_alias=_zenoh("zenoh_listen")
    )
    zenoh_multicast: bool = Field(False, validation_alias=_zenoh("zenoh_multicast"))
    """Multicast scouting; off by default (containers and CI carry no multicast)."""
    instance: str = Field("0", validation_alias=_zenoh("instance"))
    log_level: str = Field("INFO", validation_alias=_zenoh("log_level"))
    realtime_priority: int = Field(0, ge=0, le=99, validation_alias=_zenoh("realtime_priority"))
    """SCHED_FIFO priority of the control loop's services (sim_robot, perception, orchestrator,
    pinn); 0: the normal scheduler (`services/common/priority.py` `realtime`)."""
    stall_restart_s: float = Field(5.0, ge=0, le=60, validation_alias=_zenoh("stall_restart_s"))
    """A process stopped this long restarts itself in place (`services/common/stall.py`); 0: never.
    Under the 7.5 s after which Zenoh peers (10 s lease, keep-alive every 2.5 s) may drop it."""

    _split_endpoints = field_validator("zenoh_connect", "zenoh_listen", mode="before")(split_commas)
