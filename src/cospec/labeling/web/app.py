"""The labelling web page: a FastAPI app over one run directory's batches.

Every route names a batch by its iteration number and a trace by its index; nothing from a
request is ever joined onto a file-system path. The page and its two assets are read from the
package once, at start. Errors are JSON ``{"error": "..."}`` with a 4xx status, never a traceback.
"""

from __future__ import annotations

import html
import ipaddress
import json
import logging
import secrets
import string
from importlib import resources
from pathlib import Path
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, RedirectResponse, Response
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException as StarletteHTTPException

from cospec.labeling.store import (
    GIVEN,
    BatchClosedError,
    LabelBatch,
    check_labeller,
    current_records,
    find_batches,
)

__all__ = ["create_app", "is_loopback", "LOOPBACK_HOSTS", "TOKEN_HEADER", "TOKEN_COOKIE"]

log = logging.getLogger("cospec.labeling.web")

LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1")
TOKEN_HEADER = "x-cospec-token"
TOKEN_COOKIE = "cospec_token"
MAX_BODY = 4096
HISTORY_LEN = 200


class ApiError(Exception):
    """A request the app refuses, with the status and the message to send."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status
        self.message = message


def _asset(name: str) -> str:
    return resources.files("cospec.labeling").joinpath(name).read_text(encoding="utf-8")


def is_loopback(host: str) -> bool:
    """True for 127.0.0.0/8, ::1 and "localhost"."""
    if host in LOOPBACK_HOSTS:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _host_name(host_header: str) -> str:
    """The host part of a Host header (without port; IPv6 brackets removed)."""
    h = host_header.strip().lower()
    if h.startswith("["):
        return h[1 : h.find("]")] if "]" in h else h
    return h.rsplit(":", 1)[0] if h.count(":") == 1 else h


def create_app(
    run_dir: Path,
    *,
    token: str | None = None,
    check_host: bool = True,
    labeller: str = "human",
) -> FastAPI:
    """The app serving ``run_dir/to_label/``.

    token: when set, every request must carry it (``?token=``, the ``X-Cospec-Token`` header,
    or the cookie the page sets on first use); otherwise 401.
    check_host: refuse a ``Host`` header that is not a loopback name (DNS-rebinding guard), for
    servers bound to loopback.
    """
    run_dir = Path(run_dir)
    labeller = check_labeller(labeller)
    page_template = string.Template(_asset("templates/page.html"))
    assets = {
        "app.js": (_asset("static/app.js"), "text/javascript; charset=utf-8"),
        "style.css": (_asset("static/style.css"), "text/css; charset=utf-8"),
    }
    batches: dict[int, LabelBatch] = {}

    app = FastAPI(title="cospec labelling", docs_url=None, redoc_url=None, openapi_url=None)

    # -- helpers ----------------------------------------------------------------------------
    def batch(it: int) -> LabelBatch:
        found = find_batches(run_dir)
        if it not in found:
            raise ApiError(404, f"there is no batch for iteration {it} in this run")
        b = batches.get(it)
        if b is None or b.label_dir != found[it]:
            b = batches[it] = LabelBatch(found[it])
        return b

    def trace_index(b: LabelBatch, i: int) -> int:
        if not 0 <= i < b.n:
            raise ApiError(404, f"trace {i} does not exist: iteration {b.iteration} has {b.n}")
        return i

    def state(b: LabelBatch) -> dict[str, Any]:
        records = b.log.records()
        current = current_records(records, b.n)
        labels = [r.label if r else None for r in current]
        found = find_batches(run_dir)
        position = {id(r): k for k, r in enumerate(records)}
        given = sorted(
            (r for r in current if r is not None), key=lambda r: position[id(r)], reverse=True
        )
        return {
            "iteration": b.iteration,
            "case": b.case_name,
            "n": b.n,
            "labels": labels,
            "given": sum(lab in GIVEN for lab in labels),
            "counts": {
                "safe": labels.count("safe"),
                "unsafe": labels.count("unsafe"),
                "skip": labels.count("skip"),
                "pending": labels.count(None),
            },
            "complete": b.is_complete(labels),
            "closed": b.closed is not None,
            "iterations": sorted(found),
            "latest_iteration": max(found) if found else None,
            "fingerprint": b.meta["fingerprint"],
            "has_anim": [b.anim_path(i).is_file() for i in range(b.n)],
            "current": [
                {"index": r.index, "label": r.label, "time": r.time, "labeller": r.labeller}
                for r in given[:HISTORY_LEN]
            ],
        }

    async def json_body(request: Request) -> dict[str, Any]:
        ctype = request.headers.get("content-type", "").split(";")[0].strip().lower()
        if ctype != "application/json":
            raise ApiError(415, "send the request body as application/json")
        body = await request.body()
        if len(body) > MAX_BODY:
            raise ApiError(413, f"request body is larger than {MAX_BODY} bytes")
        try:
            obj = json.loads(body or b"null")
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ApiError(400, f"request body is not valid JSON: {exc}") from None
        if not isinstance(obj, dict):
            raise ApiError(400, "request body must be a JSON object")
        return obj

    def body_labeller(obj: dict[str, Any]) -> str:
        name = obj.get("labeller", labeller)
        try:
            return check_labeller(name)
        except ValueError as exc:
            raise ApiError(400, str(exc)) from None

    # -- guards -----------------------------------------------------------------------------
    @app.middleware("http")
    async def guard(request: Request, call_next):
        if check_host:
            host = _host_name(request.headers.get("host", ""))
            if not is_loopback(host):
                return JSONResponse(
                    {"error": "this server answers only requests addressed to 127.0.0.1"},
                    status_code=403,
                )
        set_cookie = False
        if token is not None:
            given = (
                request.headers.get(TOKEN_HEADER)
                or request.query_params.get("token")
                or request.cookies.get(TOKEN_COOKIE)
                or ""
            )
            if not secrets.compare_digest(given.encode(), token.encode()):
                return JSONResponse(
                    {"error": "missing or wrong token: open the address printed at start"},
                    status_code=401,
                )
            set_cookie = request.cookies.get(TOKEN_COOKIE) != token
        response = await call_next(request)
        if set_cookie:
            response.set_cookie(TOKEN_COOKIE, token, httponly=True, samesite="strict")
        response.headers["X-Content-Type-Options"] = "nosniff"
        response.headers["Referrer-Policy"] = "no-referrer"
        response.headers["X-Frame-Options"] = "DENY"
        return response

    @app.exception_handler(ApiError)
    async def api_error(request: Request, exc: ApiError) -> JSONResponse:
        return JSONResponse({"error": exc.message}, status_code=exc.status)

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        message = {404: "no such page", 405: "method not allowed here"}.get(
            exc.status_code, str(exc.detail)
        )
        return JSONResponse({"error": message}, status_code=exc.status_code)

    @app.exception_handler(RequestValidationError)
    async def validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
        return JSONResponse({"error": "malformed request"}, status_code=400)

    @app.exception_handler(Exception)
    async def internal_error(request: Request, exc: Exception) -> JSONResponse:
        log.exception("error while answering %s", request.url.path)
        return JSONResponse(
            {"error": f"internal error ({type(exc).__name__}); see the server's log"},
            status_code=500,
        )

    # -- pages ------------------------------------------------------------------------------
    @app.get("/")
    def index() -> Response:
        found = find_batches(run_dir)
        if found:
            return RedirectResponse(f"/iter/{max(found)}", status_code=303)
        return Response(_waiting_page(), media_type="text/html; charset=utf-8")

    @app.get("/iter/{it:int}")
    def page(it: int) -> Response:
        b = batch(it)
        st = state(b)
        initial = json.dumps({"state": st, "labeller": labeller}).replace("</", "<\\/")
        body = page_template.substitute(
            case=html.escape(b.case_name),
            iteration=b.iteration,
            n=b.n,
            given=st["given"],
            percent=round(100 * st["given"] / max(b.n, 1)),
            labeller=html.escape(labeller),
            initial_json=initial,
        )
        return Response(body, media_type="text/html; charset=utf-8")

    @app.get("/static/{name}")
    def static(name: str) -> Response:
        if name not in assets:
            raise ApiError(404, "no such file")
        text, media = assets[name]
        return Response(text, media_type=media, headers={"Cache-Control": "no-cache"})

    @app.get("/favicon.ico")
    def favicon() -> Response:
        return Response(status_code=204)

    # -- API --------------------------------------------------------------------------------
    @app.get("/api/latest")
    def latest() -> dict[str, Any]:
        found = find_batches(run_dir)
        return {"latest_iteration": max(found) if found else None, "iterations": sorted(found)}

    @app.get("/api/iter/{it:int}/state")
    def get_state(it: int) -> dict[str, Any]:
        return state(batch(it))

    @app.get("/api/iter/{it:int}/trace/{i:int}")
    def trace_info(it: int, i: int) -> dict[str, Any]:
        from cospec.labeling.summary import trace_summary

        b = batch(it)
        trace, length = b.trace(trace_index(b, i))
        return {
            "index": i,
            "length": length,
            "summary": trace_summary(trace, b.signals, b.scene),
            "label": b.labels()[i],
            "has_anim": b.anim_path(i).is_file(),
        }

    @app.get("/api/iter/{it:int}/trace/{i:int}/plot.png")
    def plot(it: int, i: int) -> Response:
        b = batch(it)
        path = b.ensure_plot(trace_index(b, i))
        return Response(
            path.read_bytes(),
            media_type="image/png",
            headers={"Cache-Control": "private, max-age=3600"},
        )

    @app.get("/api/iter/{it:int}/trace/{i:int}/anim.gif")
    def anim(it: int, i: int) -> Response:
        b = batch(it)
        path = b.anim_path(trace_index(b, i))
        if not path.is_file():
            raise ApiError(404, f"trace {i} has no animation")
        return Response(
            path.read_bytes(),
            media_type="image/gif",
            headers={"Cache-Control": "private, max-age=3600"},
        )

    @app.post("/api/iter/{it:int}/label")
    async def give(it: int, request: Request) -> dict[str, Any]:
        b = batch(it)
        obj = await json_body(request)
        index, label = obj.get("index"), obj.get("label")
        if isinstance(index, bool) or not isinstance(index, int):
            raise ApiError(400, "field 'index' must be an integer trace index")
        trace_index(b, index)
        if label not in ("safe", "unsafe", "skip"):
            raise ApiError(400, "field 'label' must be 'safe', 'unsafe' or 'skip'")
        who = body_labeller(obj)

        def work() -> dict[str, Any]:  # file lock and fsync: off the event loop
            try:
                b.give(index, label, who)
            except BatchClosedError as exc:
                raise ApiError(409, str(exc)) from None
            return state(b)

        return await run_in_threadpool(work)

    @app.post("/api/iter/{it:int}/undo")
    async def undo(it: int, request: Request) -> dict[str, Any]:
        b = batch(it)
        obj = await json_body(request)
        who = body_labeller(obj)

        def work() -> dict[str, Any]:
            try:
                undone = b.undo(who)
            except BatchClosedError as exc:
                raise ApiError(409, str(exc)) from None
            return {**state(b), "undone": undone}

        return await run_in_threadpool(work)

    return app


def _waiting_page() -> str:
    return (
        "<!doctype html><html lang='en'><head><meta charset='utf-8'>"
        "<title>cospec · waiting for rollouts</title>"
        "<link rel='stylesheet' href='/static/style.css'></head>"
        "<body class='waiting'><main class='empty'><h1>Nothing to label yet</h1>"
        "<p>The run has not written any rollouts for labelling. "
        "This page opens them as soon as they arrive.</p></main>"
        "<script>setInterval(async () => { const r = await fetch('/api/latest');"
        " const j = await r.json(); if (j.latest_iteration !== null)"
        " location.href = '/iter/' + j.latest_iteration; }, 2000);</script>"
        "</body></html>"
    )
