"""One module per noun, each an `APIRouter(prefix=..., tags=[...])`."""
