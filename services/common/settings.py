"""The bus settings every service shares. Each service's `config.py` subclasses `ServiceSettings`
with its own env prefix; the Zenoh fields keep one name everywhere (`PINNBOT_ZENOH_*`), so that
docker-compose and the embedded launcher set the bus once for all services.
"""

from __future__ import annotations

from pathlib import Path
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
    zenoh_tls_dir: Path | None = Field(None, validation_alias=_zenoh("zenoh_tls_dir"))
    """A folder of `make pki` (`services.stack.pki`): with it every link is mutual TLS, every
    endpoint `tls/...`, the session presents `<zenoh_tls_identity>.pem`, and a router or peer
    applies the access rules (`services.common.access`). Unset (or empty): plain TCP."""
    zenoh_tls_identity: str | None = Field(
        None, pattern=r"^[a-z][a-z0-9_]{0,62}$", validation_alias=_zenoh("zenoh_tls_identity")
    )
    """Whose certificate the session presents; unset: the service's kind, which
    `services.common.runtime.load_settings` fills in (sim_robot, pinn, gateway, ...)."""
    zenoh_insecure: bool = Field(False, validation_alias=_zenoh("zenoh_insecure"))
    """Listen beyond loopback on plain TCP all the same. Without TLS a service or router asked to
    listen on another address than 127.0.0.0/8, ::1 or localhost refuses to start; this is for a
    network that only pinnbot's processes reach (a container network, the two-host bench's
    namespaces), until those run on TLS too."""
    instance: str = Field("0", validation_alias=_zenoh("instance"))
    log_level: str = Field("INFO", validation_alias=_zenoh("log_level"))
    realtime_priority: int = Field(0, ge=0, le=99, validation_alias=_zenoh("realtime_priority"))
    """SCHED_FIFO priority of the control loop's services (sim_robot, perception, orchestrator,
    pinn); 0: the normal scheduler (`services/common/priority.py` `realtime`)."""
    stall_restart_s: float = Field(5.0, ge=0, le=60, validation_alias=_zenoh("stall_restart_s"))
    """A process stopped this long restarts itself in place (`services/common/stall.py`); 0: never.
    Under the 7.5 s after which Zenoh peers (10 s lease, keep-alive every 2.5 s) may drop it."""

    _split_endpoints = field_validator("zenoh_connect", "zenoh_listen", mode="before")(split_commas)

    @field_validator("zenoh_tls_dir", "zenoh_tls_identity", mode="before")
    @classmethod
    def _empty_is_unset(cls, value: object) -> object:
        # `PINNBOT_ZENOH_TLS_DIR=` in a compose file or a Makefile means no TLS, not the cwd.
        return None if isinstance(value, str) and not value.strip() else value
