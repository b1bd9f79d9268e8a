"""Settings of the gateway (env prefix `PINNBOT_GATEWAY_`; `api_token` and `data_dir` also read the
names shared with the other services, `PINNBOT_API_TOKEN` and `PINNBOT_DATA_DIR`).

The app gets this object as it is (`create_app(settings, ...)`): each default lives here once, and
a field keeps its name from the env var to its use.
"""

from __future__ import annotations

import ipaddress
from pathlib import Path
from typing import Annotated

from pydantic import AliasChoices, Field, SecretStr, field_validator, model_validator
from pydantic_settings import NoDecode, SettingsConfigDict

from services.common.messages import Identifier
from services.common.settings import ServiceSettings, env_alias, split_commas

PREFIX = "PINNBOT_GATEWAY_"


def _alias(name: str, *shared: str) -> AliasChoices:
    return env_alias(PREFIX, name, *shared)


def is_loopback(host: str) -> bool:
    if host.strip().lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip().strip("[]")).is_loopback
    except ValueError:
        return False


class GatewaySettings(ServiceSettings):
    model_config = SettingsConfigDict(env_prefix=PREFIX, extra="ignore", populate_by_name=True)

    robots: Annotated[list[Identifier], NoDecode] = Field(default_factory=lambda: ["arm0"])
    """The robots the gateway serves (comma-separated in env)."""
    pinn_replicas: int = Field(1, ge=1, le=64)
    """How many pinn replicas the stack runs: with fewer alive (at least one), `/readyz` stays 200
    and names the stack degraded."""
    http_host: str = Field("127.0.0.1", min_length=1)
    """Where the HTTP server listens; beyond loopback only with `api_token`."""
    http_port: int = Field(8080, ge=0, le=65535)
    api_token: SecretStr | None = Field(
        None, validation_alias=_alias("api_token", "PINNBOT_API_TOKEN")
    )
    """With a token, every mutating route needs `Authorization: Bearer <token>`."""
    data_dir: Path = Field(
        Path("out/data"), validation_alias=_alias("data_dir", "PINNBOT_DATA_DIR")
    )
    """The job store is `<data_dir>/jobs.sqlite`."""
    nice: int = Field(5, ge=0, le=19)
    """The gateway's CPU niceness: the loop's processes come first when the cores are busy."""
    max_body_bytes: int = Field(4 * 1024 * 1024, gt=0, le=256 * 1024 * 1024)
    """Larger request bodies get 413."""
    max_binary_body_bytes: int = Field(192 * 1024 * 1024, gt=0, le=1024 * 1024 * 1024)
    """Larger Apache Arrow bodies of `POST /infer` get 413: 1,048,576 rows of a 7-joint arm's
    poses with their seeds are 118 MB."""
    infer_chunk_rows: int = Field(65_536, ge=1, le=1_048_576)
    """A binary batch of more rows goes to pinn as chunks of at most this many, on every live pinn
    replica at once (65,536: measured by `python -m bench.http_batch`; smaller chunks cost more
    round trips, larger ones keep a replica busy for longer per chunk and the other idle at the end)."""
    infer_chunks_in_flight: int = Field(2, ge=1, le=8)
    """Chunks sent to one pinn replica before its first answer came: with 2, the next chunk is
    already there when the replica finishes one."""
    max_epochs: int = Field(100_000, ge=1, le=100_000)
    """`POST /train` refuses more epochs than this (the schemathesis run sets 5)."""
    max_train_points: int = Field(2_000_000, ge=4, le=3_000_000)
    """`POST /train` refuses a dataset whose n_train + n_eval + n_collocation exceeds this."""
    infer_timeout_s: float = Field(5.0, gt=0, le=120)
    """How long `POST /infer` waits for the pinn service (plus 50 µs per batch target)."""
    bus_timeout_s: float = Field(3.0, gt=0, le=60)
    """How long the gateway waits for pinn, sim_robot and the loop on jobs, models, scene and state."""
    read_cache_s: float = Field(0.05, ge=0, le=10)
    """`GET /robots/{id}/state` is served from reads of sim_robot and the loop at most this old, so
    that HTTP load never becomes query load on the loop's processes; 0: ask every time."""
    job_grace_s: float = Field(30.0, ge=0, le=3600)
    """A job is failed once the pinn service has been unreachable this long."""
    job_poll_s: float = Field(2.0, gt=0, le=600)
    """How often the gateway asks pinn about unfinished jobs (catches vanished workers, lost updates)."""
    ready_debounce_s: float = Field(3.0, ge=0, le=60)
    """A liveliness token gone for less than this still counts as present for /readyz."""
    console_camera_scale: int = Field(4, ge=1, le=8)
    """The console's camera stream shows each camera pixel as this many pixels a side."""
    console_jpeg_quality: int = Field(80, ge=10, le=100)
    console_events_hz: float = Field(30.0, ge=1, le=100)
    """Top-view updates a second on `GET /robots/{robot_id}/events` (of the 200 Hz joint states)."""
    console_scene_hz: float = Field(2.0, ge=0.1, le=20)
    """How often the console's top view asks sim_robot and the loop for the objects and the target."""

    _split_list = field_validator("robots", mode="before")(split_commas)

    @field_validator("robots")
    @classmethod
    def _some_robot(cls, value: list[str]) -> list[str]:
        if not value:
            raise ValueError("at least one robot id")
        return value

    @model_validator(mode="after")
    def _token_beyond_loopback(self) -> GatewaySettings:
        # An empty token counts as none: `PINNBOT_API_TOKEN=` in a compose file must not open the API.
        if self.api_token is not None and not self.api_token.get_secret_value():
            self.api_token = None
        if not is_loopback(self.http_host) and self.api_token is None:
            raise ValueError(
                f"api_token: required to listen on {self.http_host!r} (beyond loopback); set PINNBOT_API_TOKEN "
                "(then POST/DELETE need 'Authorization: Bearer <token>') or listen on 127.0.0.1"
            )
        return self

    @property
    def token(self) -> str | None:
        return self.api_token.get_secret_value() if self.api_token is not None else None
