"""Exceptions to answers: one status and one sentence per error, for REST, ``/ws`` and rosbridge.

:data:`EXCEPTION_HANDLERS` is the app's exception-handler table. Every answer is
``{"error": "..."}`` (plus ``"storage"`` for a database that cannot be written); client input
never gets a 5xx answer.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Coroutine, Sequence
from typing import Any

from fastapi.exceptions import RequestValidationError
from starlette.requests import Request
from starlette.responses import JSONResponse, Response

from augmap.errors import AugmapError, InputError, NotAvailableError, StateError
from augmap.jsonio import short_repr
from augmap.session.store import StorageError

log = logging.getLogger("augmap.server")

#: the edit shapes whose name pydantic puts in an error's location (the union's tag)
_EDIT_TAGS = frozenset({"cells", "stroke", "line", "polygon", "rectangle", "circle"})


class ApiError(AugmapError):
    """An HTTP answer other than 200, with its status code."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status


def error_answer(e: BaseException) -> tuple[int, str]:
    """(HTTP status, message) of an exception, the same for REST, ``/ws`` and rosbridge.

    Raises:
        BaseException: ``e`` itself when it is no error a client caused (a fault).
    """
    if isinstance(e, ApiError | StorageError):
        return e.status, str(e)
    if isinstance(e, InputError):
        return 422, str(e)
    if isinstance(e, StateError):
        return 409, str(e)
    if isinstance(e, NotAvailableError):
        return 501, str(e)
    if isinstance(e, AugmapError):
        return 400, str(e)
    if isinstance(e, RequestValidationError):
        return 422, validation_message(e.errors())
    if isinstance(e, RecursionError):
        return 422, "input nested too deeply"
    if isinstance(e, ValueError | OverflowError):
        return 422, f"invalid value: {str(e)[:200]}"
    if isinstance(e, MemoryError):
        return 413, "the request needs more memory than the server has"
    raise e


def validation_message(errors: Sequence[Any]) -> str:
    """Pydantic errors of a request body as the library words them: ``edits[2]: field
    'points.0.1': Input should be a finite number (got inf)``."""
    parts = []
    for er in list(errors)[:3]:
        loc = [x for x in er.get("loc", ()) if x != "body"]
        where = ""
        if len(loc) >= 2 and loc[0] == "edits" and isinstance(loc[1], int):
            where = f"edits[{loc[1]}]: "
            loc = loc[2:]
            if loc and loc[0] in _EDIT_TAGS:
                loc = loc[1:]
        field = ".".join(str(x) for x in loc)
        got = f" (got {short_repr(er['input'])})" if "input" in er else ""
        text = f"field '{field}': {er['msg']}" if field else str(er["msg"])
        parts.append(f"{where}{text}{got}")
    return "; ".join(parts) or "invalid request"


def _answer(request: Request, e: Exception) -> Response:
    status, why = error_answer(e)
    body: dict[str, Any] = {"error": why}
    if isinstance(e, StorageError):
        body["storage"] = e.kind  # logged once per episode by the store, not per request
    elif status >= 500:
        log.warning("%s %s: %s", request.method, request.url.path, why)
    return JSONResponse(body, status_code=status)


async def _handle(request: Request, e: Exception) -> Response:
    return _answer(request, e)


Handler = Callable[[Request, Any], Coroutine[Any, Any, Response]]

#: the app's exception handlers: every error a request can cause, to one JSON answer
EXCEPTION_HANDLERS: dict[int | type[Exception], Handler] = {
    kind: _handle
    for kind in (
        ApiError,
        StorageError,
        InputError,
        StateError,
        NotAvailableError,
        AugmapError,
        RequestValidationError,
        RecursionError,
        OverflowError,
        ValueError,
        MemoryError,
    )
}
