"""Writes to the edit log: new edits, undo, redo."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Body, Request

from augmap.server import actions
from augmap.server.bodies import EditsBody, UndoBody
from augmap.server.state import WriteRoute, server

router = APIRouter(route_class=WriteRoute, tags=["edits"])


@router.post("/api/edits")
async def post_edits(request: Request, body: EditsBody) -> dict[str, Any]:
    """Apply edits; answers with their ids once they are durable (committed to SQLite)."""
    st = server(request)
    ids, v = await actions.apply_body(st, body, request.headers.get("x-augmap-author"))
    return {"ids": ids, "version": v}


async def _undo_redo(request: Request, which: str, body: UndoBody | None) -> dict[str, Any]:
    rec, v = await actions.undo_redo(server(request), which, body.author if body else None)
    return {"edit": rec, "version": v}


@router.post("/api/undo")
async def post_undo(request: Request, body: UndoBody | None = Body(None)) -> dict[str, Any]:
    """Undo the latest active edit (of ``author`` if given); ``edit`` is null if none."""
    return await _undo_redo(request, "undo", body)


@router.post("/api/redo")
async def post_redo(request: Request, body: UndoBody | None = Body(None)) -> dict[str, Any]:
    """Redo the latest undone edit (of ``author`` if given); ``edit`` is null if none."""
    return await _undo_redo(request, "redo", body)
