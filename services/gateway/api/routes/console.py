"""`GET /`: the live web console, a page with its script and style served from the package
(`services/gateway/console/`): no CDN, no build step, it works with no internet."""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter
from fastapi.responses import FileResponse
from pydantic import BaseModel

from services.gateway.api.deps import SettingsDep
from services.gateway.api.errors import ApiError

router = APIRouter(tags=["console"])

CONSOLE_DIR = Path(__file__).resolve().parents[2] / "console"
ASSETS = {"console.js": "text/javascript", "table.js": "text/javascript", "console.css": "text/css"}


class ConsoleInfo(BaseModel):
    robots: list[str]
    token_required: bool
    """The page asks for the token once, then sends it as a Bearer header on POST and DELETE."""


@router.get("/", include_in_schema=False)
def read_console() -> FileResponse:
    return FileResponse(
        CONSOLE_DIR / "index.html", media_type="text/html", headers={"Cache-Control": "no-cache"}
    )


@router.get(
    "/console/info",
    response_model=ConsoleInfo,
    summary="What the console needs to know: the robots, whether a token is required",
)
def read_console_info(settings: SettingsDep) -> ConsoleInfo:
    return ConsoleInfo(robots=list(settings.robots), token_required=settings.token is not None)


@router.get("/console/{name}", include_in_schema=False)
def read_console_asset(name: str) -> FileResponse:
    if name not in ASSETS:
        raise ApiError(404, f"no console asset {name!r}", field="name")
    return FileResponse(
        CONSOLE_DIR / name, media_type=ASSETS[name], headers={"Cache-Control": "no-cache"}
    )
