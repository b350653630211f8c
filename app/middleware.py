"""Pure ASGI middleware (no BaseHTTPMiddleware: it would buffer server-sent events)."""

from __future__ import annotations

from starlette.types import ASGIApp, Message, Receive, Scope, Send

SECURITY_HEADERS = [
    (b"x-content-type-options", b"nosniff"),
    (b"x-frame-options", b"DENY"),
    (b"referrer-policy", b"same-origin"),
    (b"cross-origin-opener-policy", b"same-origin"),
    (b"permissions-policy", b"camera=(), microphone=(), geolocation=()"),
]

# Pages load scripts and styles only from this server; labs often work offline.
CONTENT_SECURITY_POLICY = (
    b"default-src 'self'; img-src 'self' data:; style-src 'self' 'unsafe-inline'; "
    b"script-src 'self' 'unsafe-eval'; connect-src 'self'; frame-ancestors 'none'; "
    b"base-uri 'self'; form-action 'self'"
)


# Answers that may hold personal data (participants, responses, exports, audit, sessions,
# accounts, the tablet's answers, the pages showing them) must not stay in a browser's or a
# proxy's cache: every answer gets ``no-store`` unless it sets its own Cache-Control. Only the
# static assets and the API description are public and may be cached.
_CACHEABLE_PREFIXES = ("/static/", "/vendor/", "/docs", "/redoc", "/openapi.json")
NO_STORE = (b"cache-control", b"no-store")


def may_be_cached(path: str) -> bool:
    return path.startswith(_CACHEABLE_PREFIXES)


class SecurityHeadersMiddleware:
    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        is_docs = scope["path"] in ("/docs", "/redoc") or scope["path"].startswith("/docs/")
        no_store = not may_be_cached(scope["path"])

        async def send_with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                headers = list(message.get("headers", []))
                present = {name.lower() for name, _ in headers}
                headers.extend(h for h in SECURITY_HEADERS if h[0] not in present)
                if no_store and b"cache-control" not in present:
                    headers.append(NO_STORE)
                # Swagger UI needs its own assets; everything else gets the strict policy.
                if not is_docs and b"content-security-policy" not in present:
                    headers.append((b"content-security-policy", CONTENT_SECURITY_POLICY))
                message["headers"] = headers
            await send(message)

        await self.app(scope, receive, send_with_headers)


class BodySizeLimitMiddleware:
    """Refuse request bodies over a limit with 413, whether announced or streamed.

    A body with a Content-Length over the limit is refused before it is read; the server
    enforces that the body matches its Content-Length. A body without one (chunked) is read
    up to the limit and handed on only if it fits. Bundle imports get a larger allowance.
    """

    def __init__(self, app: ASGIApp, *, max_bytes: int, large_paths: dict[str, int]) -> None:
        self.app = app
        self.max_bytes = max_bytes
        self.large_paths = large_paths

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limit = self.large_paths.get(scope["path"], self.max_bytes)
        declared = dict(scope.get("headers", [])).get(b"content-length")
        if declared is not None:
            if declared.isdigit() and int(declared) > limit:
                await _too_large(send, limit)
                return
            await self.app(scope, receive, send)
            return
        messages: list[Message] = []
        size = 0
        while True:
            message = await receive()
            messages.append(message)
            if message["type"] != "http.request":
                break
            size += len(message.get("body", b""))
            if size > limit:
                await _too_large(send, limit)
                return
            if not message.get("more_body", False):
                break
        replay = iter(messages)

        async def replay_receive() -> Message:
            try:
                return next(replay)
            except StopIteration:
                return await receive()

        await self.app(scope, replay_receive, send)


async def _too_large(send: Send, limit: int) -> None:
    body = (
        b'{"detail":"Request body too large: the limit is '
        + str(limit).encode()
        + b' bytes. Send less, or split it."}'
    )
    await send(
        {
            "type": "http.response.start",
            "status": 413,
            "headers": [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(body)).encode()),
            ],
        }
    )
    await send({"type": "http.response.body", "body": body})
