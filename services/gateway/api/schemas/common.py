"""What every body shares: the id pattern and the strict base of requests."""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

ID_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$"
PLOT_NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_-]{0,63}\.(png|svg)$"

Id = Annotated[str, Field(min_length=1, max_length=64, pattern=ID_PATTERN)]


class StrictBody(BaseModel):
    """A request body: an unknown field is a 422 naming it, not a setting silently ignored."""

    model_config = ConfigDict(extra="forbid")
