"""Every route of the app against every kind of caller: allowed exactly where intended.

The policy table below is the intended access of each route. The test walks ``app.routes``,
so a route added later without an entry here (or a matching prefix rule) fails the test.
Denied means 401/403, or for pages a redirect to the login form; allowed means anything else
(a 2xx, or a 404/409/422 about the request itself: the caller got past the access check).
"""

from __future__ import annotations

import asyncio
import json
import re
from dataclasses import dataclass
from typing import Any

import pytest
from fastapi.routing import iter_route_contexts
from fastapi.testclient import TestClient
from sqlmodel import Session, select

from app.models import Participant, Role, StudySession, Trial
from app.models.questionnaire import Response as QuestionnaireResponse
from app.models.session import SessionBlock
from app.security import CSRF_COOKIE, CSRF_HEADER, new_csrf_cookie
from app.services import tablets
from tests import factories

PRINCIPALS = ("anonymous", "tablet", "viewer", "experimenter", "admin")

# Who may call a route: the set of principals allowed.
PUBLIC = frozenset(PRINCIPALS)
SIGNED_IN = frozenset({"viewer", "experimenter", "admin"})
VIEWER = SIGNED_IN
EXPERIMENTER = frozenset({"experimenter", "admin"})
ADMIN = frozenset({"admin"})
TABLET = frozenset({"tablet"})

POLICY: dict[tuple[str, str], frozenset[str]] = {
    ("GET", "/openapi.json"): PUBLIC,
    ("GET", "/docs"): PUBLIC,
    ("GET", "/healthz"): PUBLIC,
    ("GET", "/api/version"): PUBLIC,
    ("GET", "/login"): PUBLIC,
    ("POST", "/login"): PUBLIC,
    ("POST", "/logout"): PUBLIC,
    ("GET", "/api/me"): SIGNED_IN,
    ("GET", "/api/tokens"): SIGNED_IN,
    ("POST", "/api/tokens"): SIGNED_IN,
    ("DELETE", "/api/tokens/{token_id}"): SIGNED_IN,
    ("GET", "/api/users"): ADMIN,
    ("POST", "/api/users"): ADMIN,
    ("PATCH", "/api/users/{user_id}"): ADMIN,
    ("POST", "/api/users/{user_id}/password-reset"): ADMIN,
    ("GET", "/admin/accounts"): ADMIN,
    # Choosing a password after a one-time one: the form needs the sign-in's own cookie.
    ("GET", "/password-change"): PUBLIC,
    ("POST", "/password-change"): PUBLIC,
    ("POST", "/account/password"): SIGNED_IN,
    ("GET", "/api/studies"): VIEWER,
    ("POST", "/api/studies"): EXPERIMENTER,
    ("POST", "/api/studies/from-file"): EXPERIMENTER,
    ("GET", "/api/studies/{slug}"): VIEWER,
    ("GET", "/api/studies/{slug}/protocol"): VIEWER,
    ("PUT", "/api/studies/{slug}/protocol"): EXPERIMENTER,
    ("GET", "/api/studies/{slug}/protocol/diff"): VIEWER,
    ("POST", "/api/studies/{slug}/versions"): EXPERIMENTER,
    ("GET", "/api/studies/{slug}/allocation"): VIEWER,
    ("GET", "/api/studies/{slug}/demographics"): VIEWER,
    ("GET", "/api/studies/{slug}/baselines"): VIEWER,
    ("GET", "/api/studies/{slug}/audit"): VIEWER,
    # Study lifecycle: archive, restore, delete an empty study (experimenter and up).
    ("POST", "/api/studies/{slug}/archive"): EXPERIMENTER,
    ("POST", "/api/studies/{slug}/restore"): EXPERIMENTER,
    ("DELETE", "/api/studies/{slug}"): EXPERIMENTER,
    # The audit log across studies: experimenters run studies and need their history.
    ("GET", "/api/audit"): EXPERIMENTER,
    ("GET", "/audit"): EXPERIMENTER,
    ("GET", "/api/protocol-templates"): VIEWER,
    ("GET", "/api/protocol-templates/{name}"): VIEWER,
    ("GET", "/api/studies/{slug}/participants"): VIEWER,
    ("POST", "/api/studies/{slug}/participants"): EXPERIMENTER,
    ("GET", "/api/studies/{slug}/participants/{code}"): VIEWER,
    ("PATCH", "/api/studies/{slug}/participants/{code}"): EXPERIMENTER,
    ("POST", "/api/studies/{slug}/participants/{code}/withdraw"): EXPERIMENTER,
    ("POST", "/api/studies/{slug}/participants/{code}/sessions"): EXPERIMENTER,
    ("GET", "/api/studies/{slug}/sessions"): VIEWER,
    ("GET", "/api/studies/{slug}/sessions/{session_id}"): VIEWER,
    ("POST", "/api/studies/{slug}/sessions/{session_id}/start"): EXPERIMENTER,
    ("POST", "/api/studies/{slug}/sessions/{session_id}/abort"): EXPERIMENTER,
    ("PUT", "/api/studies/{slug}/sessions/{session_id}/notes"): EXPERIMENTER,
    ("POST", "/api/studies/{slug}/trials/{trial_id}/start"): EXPERIMENTER,
    ("POST", "/api/studies/{slug}/trials/{trial_id}/stop"): EXPERIMENTER,
    ("POST", "/api/studies/{slug}/trials/{trial_id}/abort"): EXPERIMENTER,
    ("POST", "/api/studies/{slug}/trials/{trial_id}/markers"): EXPERIMENTER,
    ("POST", "/api/studies/{slug}/trials/{trial_id}/human-time"): EXPERIMENTER,
    ("PATCH", "/api/studies/{slug}/trials/{trial_id}"): EXPERIMENTER,
    ("GET", "/api/studies/{slug}/trials/{trial_id}"): VIEWER,
    ("POST", "/api/studies/{slug}/blocks/{block_id}/override"): EXPERIMENTER,
    ("GET", "/api/studies/{slug}/blocks/{block_id}/task-times"): VIEWER,
    ("GET", "/api/studies/{slug}/robot-baselines"): VIEWER,
    ("POST", "/api/studies/{slug}/robot-baselines"): EXPERIMENTER,
    ("POST", "/api/studies/{slug}/sessions/{session_id}/tablet/pairing"): EXPERIMENTER,
    ("GET", "/api/studies/{slug}/sessions/{session_id}/tablet"): VIEWER,
    ("DELETE", "/api/studies/{slug}/sessions/{session_id}/tablet"): EXPERIMENTER,
    ("POST", "/api/studies/{slug}/sessions/{session_id}/responses"): EXPERIMENTER,
    ("GET", "/api/studies/{slug}/responses"): VIEWER,
    ("GET", "/api/studies/{slug}/responses/{response_id}"): VIEWER,
    ("POST", "/api/studies/{slug}/responses/{response_id}/corrections"): EXPERIMENTER,
    # Pairing needs only the code shown on the console; everything else needs the device.
    ("POST", "/api/tablet/pair"): PUBLIC,
    ("GET", "/api/tablet/state"): TABLET,
    ("GET", "/api/tablet/events"): TABLET,
    ("PUT", "/api/tablet/drafts/{block_id}/{instrument}"): TABLET,
    ("POST", "/api/tablet/responses"): TABLET,
    # An unpaired tablet may still say what it keeps (never deliver it): see test_tablet_pairing_*.
    ("PUT", "/api/tablet/held"): TABLET,
    ("GET", "/api/studies/{slug}/events"): VIEWER,
    ("GET", "/api/studies/{slug}/sessions/{session_id}/events"): VIEWER,
    ("GET", "/tablet"): PUBLIC,
    ("GET", "/api/studies/{slug}/trials/{trial_id}/metrics"): VIEWER,
    ("GET", "/api/studies/{slug}/metrics"): VIEWER,
    ("GET", "/api/robots"): VIEWER,
    ("GET", "/api/robots/{robot_id}/ros"): VIEWER,
    ("GET", "/api/robot-summaries"): VIEWER,
    ("GET", "/api/robot-summaries/{summary_id}"): VIEWER,
    ("POST", "/api/robot-summaries/{summary_id}/attach"): EXPERIMENTER,
    ("POST", "/api/robot-summaries/{summary_id}/discard"): EXPERIMENTER,
    ("POST", "/api/trials/{trial_id}/rosbag"): EXPERIMENTER,
    ("GET", "/api/robot-dead-letters"): VIEWER,
    ("GET", "/api/robot-dead-letters/{letter_id}"): VIEWER,
    # The robot wire contract is public documentation, like /docs.
    ("GET", "/api/schemas/"): PUBLIC,
    ("GET", "/api/schemas/{name}"): PUBLIC,
    ("GET", "/"): VIEWER,
    ("GET", "/studies/{slug}"): VIEWER,
    ("GET", "/studies/{slug}/sessions/{session_id}"): VIEWER,
    ("GET", "/studies/{slug}/results"): VIEWER,
    # Data-quality flags: everyone signed in reads them; reviewing them changes the analysis.
    ("GET", "/studies/{slug}/quality"): VIEWER,
    ("GET", "/api/studies/{slug}/quality-flags"): VIEWER,
    ("PUT", "/api/studies/{slug}/quality-flags/{kind}/{entity:path}/review"): EXPERIMENTER,
    ("DELETE", "/api/studies/{slug}/quality-flags/{kind}/{entity:path}/review"): EXPERIMENTER,
    # The protocol editor: viewers read it; the page shows write controls to experimenters.
    ("GET", "/studies/{slug}/protocol"): VIEWER,
    ("GET", "/studies/{slug}/responses"): VIEWER,
    ("GET", "/studies/{slug}/responses/{response_id}"): VIEWER,
    ("GET", "/studies/{slug}/sessions/{session_id}/paper"): EXPERIMENTER,
    ("GET", "/studies/{slug}/data"): VIEWER,
    ("GET", "/api/studies/{slug}/results"): VIEWER,
    ("GET", "/studies/{slug}/monitor"): VIEWER,
    ("GET", "/api/studies/{slug}/monitor"): VIEWER,
    # plotly.js, from the plotly package: a static asset like /static.
    ("GET", "/vendor/plotly-cartesian.min.js"): PUBLIC,
    # Swagger UI's script and styles for /docs, from the swagger-ui-bundle-v2 package.
    ("GET", "/vendor/swagger-ui/{name}"): PUBLIC,
    ("GET", "/account"): SIGNED_IN,
    ("POST", "/account/tokens"): SIGNED_IN,
    ("POST", "/account/tokens/{token_id}/revoke"): SIGNED_IN,
    ("GET", "/static"): PUBLIC,
    # Exports and statistics: the analyst's reads (viewer and up); imports create studies.
    ("GET", "/api/studies/{slug}/statistics"): VIEWER,
    ("GET", "/api/studies/{slug}/export/bundle.zip"): VIEWER,
    ("GET", "/api/studies/{slug}/export/{name}"): VIEWER,
    ("POST", "/api/studies/import"): EXPERIMENTER,
    # Benchmarks across studies: viewers read them, experimenters create and edit them.
    ("GET", "/api/benchmarks"): VIEWER,
    ("POST", "/api/benchmarks"): EXPERIMENTER,
    ("GET", "/api/benchmarks/{slug}"): VIEWER,
    ("POST", "/api/benchmarks/{slug}/studies"): EXPERIMENTER,
    ("DELETE", "/api/benchmarks/{slug}/studies/{study_slug}"): EXPERIMENTER,
    ("GET", "/api/benchmarks/{slug}/comparison"): VIEWER,
    ("GET", "/api/benchmarks/{slug}/replication"): VIEWER,
    ("GET", "/api/benchmarks/{slug}/bundle.zip"): VIEWER,
    ("POST", "/api/benchmarks/import"): EXPERIMENTER,
    # The benchmark pages: viewers read them; they show write controls to experimenters.
    ("GET", "/benchmarks"): VIEWER,
    ("GET", "/benchmarks/{slug}"): VIEWER,
    # Dependence models: experimenters fit them, viewers read them and the predictions.
    ("POST", "/api/benchmarks/{slug}/dependence-models"): EXPERIMENTER,
    ("GET", "/api/benchmarks/{slug}/dependence-models"): VIEWER,
    ("GET", "/api/benchmarks/{slug}/predictions"): VIEWER,
    ("GET", "/api/dependence-models/{model_id}"): VIEWER,
    # Simulation runs: an experimenter (or the simulator on their token) plans them.
    ("POST", "/api/studies/{slug}/simulation-runs"): EXPERIMENTER,
}

# Rules by path prefix, for families of routes (none today: every route has its own entry).
PREFIX_RULES: list[tuple[str, str, frozenset[str]]] = []

# Writes a viewer may make: only to their own account, never to study data.
SELF_SERVICE_WRITES = {
    ("POST", "/login"),
    ("POST", "/logout"),
    ("POST", "/api/tokens"),
    ("DELETE", "/api/tokens/{token_id}"),
    ("POST", "/account/tokens"),
    ("POST", "/account/tokens/{token_id}/revoke"),
    ("POST", "/account/password"),
    ("POST", "/password-change"),
    ("POST", "/api/tablet/pair"),
}

STREAMING_PATHS = re.compile(r"/events$")


def policy_for(method: str, path: str) -> frozenset[str] | None:
    if (method, path) in POLICY:
        return POLICY[(method, path)]
    for rule_method, prefix, allowed in PREFIX_RULES:
        if method == rule_method and path.startswith(prefix):
            return allowed
    return None


def app_operations(app: Any) -> list[tuple[str, str]]:
    """Every (method, path) the app serves, mounts included (as GET)."""
    operations = []
    for route in iter_route_contexts(app.routes):
        methods = route.methods or {"GET"}  # a mount (static files) answers GET
        for method in sorted(methods - {"HEAD", "OPTIONS"}):
            operations.append((method, route.path))
    return operations


def test_every_route_has_a_policy(app) -> None:  # type: ignore[no-untyped-def]
    missing = [op for op in app_operations(app) if policy_for(*op) is None]
    assert not missing, f"routes without an access policy in this test: {missing}"
    stale = set(POLICY) - set(app_operations(app))
    assert not stale, f"policy entries for routes that no longer exist: {sorted(stale)}"


def test_viewer_never_writes_study_data() -> None:
    for (method, path), allowed in POLICY.items():
        if method != "GET" and "viewer" in allowed:
            assert (method, path) in SELF_SERVICE_WRITES, (method, path)


@dataclass
class World:
    values: dict[str, str]
    other_session_id: int
    other_block_id: int


def build_world(db: Session, users: dict[str, Any]) -> World:
    study = factories.make_study(db, slug="matrix")
    visit = factories.visit_awaiting_questionnaire(db, study)
    other = factories.visit_awaiting_questionnaire(db, study)
    block = db.exec(select(SessionBlock).where(SessionBlock.session_id == visit.id)).first()
    other_block = db.exec(select(SessionBlock).where(SessionBlock.session_id == other.id)).first()
    trial = db.exec(select(Trial).where(Trial.session_id == visit.id)).first()
    summary = factories.store_summary(db)
    participant_code = db.get(Participant, visit.participant_id).code  # type: ignore[union-attr]
    # An account for the admin routes to change (not the caller).
    account = factories.make_user(db, Role.viewer, username="matrix-account")
    assert block and other_block and trial and summary
    values = {
        "slug": study.slug,
        "session_id": str(visit.id),
        "trial_id": str(trial.id),
        "block_id": str(block.id),
        "code": participant_code,
        "response_id": "1",
        "summary_id": str(summary.id),
        "letter_id": "1",
        "name": "carton-task",
        "instrument": "rosas",
        "robot_id": "robot-1",
        "kind": "straightlining",
        "entity": "1",
        "user_id": str(account.id),
        "study_slug": study.slug,
        "model_id": "999999",  # no such dependence model: allowed roles get 404
    }
    return World(values, other.id, other_block.id)  # type: ignore[arg-type]


def concrete(path: str, values: dict[str, str], principal: str, token_ids: dict[str, int]) -> str:
    if path == "/static":
        return "/static/js/console.js"
    if path == "/api/schemas/{name}":
        return "/api/schemas/robot-summary"
    values = {**values, "token_id": str(token_ids.get(principal, 999999))}
    return re.sub(r"{(\w+)}", lambda m: values[m.group(1)], path)


async def _asgi_status(app: Any, method: str, path: str, headers: dict[str, str]) -> int:
    """The status of a streaming route: read the response head, then hang up."""
    sent_body = False

    async def receive() -> dict[str, Any]:
        nonlocal sent_body
        if not sent_body:
            sent_body = True
            return {"type": "http.request", "body": b"", "more_body": False}
        return {"type": "http.disconnect"}

    status: list[int] = []

    async def send(message: dict[str, Any]) -> None:
        if message["type"] == "http.response.start":
            status.append(message["status"])

    scope = {
        "type": "http",
        "asgi": {"version": "3.0"},
        "http_version": "1.1",
        "method": method,
        "scheme": "http",
        "path": path,
        "raw_path": path.encode(),
        "query_string": b"",
        "root_path": "",
        "headers": [(k.lower().encode(), v.encode()) for k, v in headers.items()],
        "client": ("127.0.0.1", 50000),
        "server": ("127.0.0.1", 80),
        "state": {},
    }
    await asyncio.wait_for(app(scope, receive, send), timeout=30)
    return status[0]


def is_denied(method: str, status: int, location: str) -> bool:
    """401/403; a page (GET) sends a browser without a login to the login form instead."""
    redirected_to_login = status == 303 and location.startswith("/login?next=")
    return status in (401, 403) or (method == "GET" and redirected_to_login)


@pytest.mark.parametrize("principal", PRINCIPALS)
def test_access_matrix(app, client: TestClient, db: Session, principal: str) -> None:  # type: ignore[no-untyped-def]
    users = {role: factories.make_user(db, role) for role in ("viewer", "experimenter", "admin")}
    tokens = {role: factories.make_token(db, user) for role, user in users.items()}
    # A second token per user, so that revoking one does not sign the caller out mid-test.
    spare_ids: dict[str, int] = {}
    from app.services.users import create_api_token

    for role, user in users.items():
        spare, _secret = create_api_token(db, user=user, name="spare")
        spare_ids[role] = spare.id  # type: ignore[assignment]
    world = build_world(db, users)

    csrf_cookie = new_csrf_cookie()
    cookies = {CSRF_COOKIE: csrf_cookie}
    headers = {CSRF_HEADER: app.state.signer.csrf_token_for(csrf_cookie)}
    if principal == "tablet":
        visit = db.get(StudySession, int(world.values["session_id"]))
        pairing = tablets.create_pairing(db, visit=visit, public_url="http://x", actor=None)
        _device, device_token = tablets.pair_device(db, code=pairing.code)
        cookies["hcbench_tablet"] = device_token
    elif principal != "anonymous":
        headers.update(factories.bearer(tokens[principal]))

    wrong: list[str] = []
    for method, path in app_operations(app):
        allowed = policy_for(method, path)
        assert allowed is not None
        url = concrete(path, world.values, principal, spare_ids)
        if STREAMING_PATHS.search(path):
            cookie_header = "; ".join(f"{k}={v}" for k, v in cookies.items())
            status = client.portal.call(
                _asgi_status, app, method, url, {**headers, "cookie": cookie_header}
            )
            location = ""
        else:
            client.cookies.clear()
            for name, value in cookies.items():
                client.cookies.set(name, value)
            kwargs: dict[str, Any] = {"headers": headers, "follow_redirects": False}
            if method != "GET":
                # An empty body: allowed callers get past the access check to a 4xx about it.
                kwargs["content"] = json.dumps({})
                kwargs["headers"] = {**headers, "content-type": "application/json"}
            response = client.request(method, url, **kwargs)
            status, location = response.status_code, response.headers.get("location", "")
        assert status < 500, f"{method} {url} as {principal}: {status}"
        denied = is_denied(method, status, location)
        if denied == (principal in allowed):
            expected = "allowed" if principal in allowed else "denied"
            wrong.append(f"{method} {path}: expected {expected}, got {status} {location}")
    assert not wrong, f"as {principal}:\n" + "\n".join(wrong)


def test_tablet_reaches_only_its_paired_visit(app, client: TestClient, db: Session) -> None:  # type: ignore[no-untyped-def]
    world = build_world(db, {})
    visit = db.get(StudySession, int(world.values["session_id"]))
    pairing = tablets.create_pairing(db, visit=visit, public_url="http://x", actor=None)
    _device, device_token = tablets.pair_device(db, code=pairing.code)
    csrf_cookie = new_csrf_cookie()
    client.cookies.set(CSRF_COOKIE, csrf_cookie)
    client.cookies.set("hcbench_tablet", device_token)
    headers = {CSRF_HEADER: app.state.signer.csrf_token_for(csrf_cookie)}

    state = client.get("/api/tablet/state")
    assert state.status_code == 200, state.text
    assert state.json()["session_id"] == visit.id

    draft = client.put(
        f"/api/tablet/drafts/{world.other_block_id}/rosas",
        json={"client_id": "7f0c1e0e-8a70-4f0e-9a57-3a1fbbd0a002", "answers": {}},
        headers=headers,
    )
    assert draft.status_code in (403, 404, 409, 422), draft.text
    submission = client.post(
        "/api/tablet/responses",
        json={
            "client_id": "7f0c1e0e-8a70-4f0e-9a57-3a1fbbd0a001",
            "block_id": world.other_block_id,
            "instrument": "rosas",
            "version": "1",
            "item_order_seed": 1,
            "answers": factories.rosas_answers(4),
            "total_time_s": 30.0,
        },
        headers=headers,
    )
    assert submission.status_code in (403, 404, 409, 422), submission.text
    assert "block" in submission.json()["detail"].lower()
    # Nothing was stored on the other visit.
    db.expire_all()
    stored = db.exec(
        select(QuestionnaireResponse).where(
            QuestionnaireResponse.session_id == world.other_session_id
        )
    ).all()
    assert stored == []


def test_revoked_tokens_fail_at_once(client: TestClient, db: Session) -> None:
    user = factories.make_user(db, Role.experimenter)
    token = factories.make_token(db, user)
    other = factories.make_token(db, user, name="other")
    assert client.get("/api/me", headers=factories.bearer(token)).status_code == 200
    ids = {
        t["name"]: t["id"]
        for t in client.get("/api/tokens", headers=factories.bearer(token)).json()
    }
    revoked = client.delete(f"/api/tokens/{ids['test']}", headers=factories.bearer(other))
    assert revoked.status_code == 200, revoked.text
    assert client.get("/api/me", headers=factories.bearer(token)).status_code == 401
    assert client.get("/api/studies", headers=factories.bearer(token)).status_code == 401
    assert client.get("/api/me", headers=factories.bearer(other)).status_code == 200


def test_unpaired_tablet_fails_at_once(app, client: TestClient, db: Session) -> None:  # type: ignore[no-untyped-def]
    world = build_world(db, {})
    visit = db.get(StudySession, int(world.values["session_id"]))
    pairing = tablets.create_pairing(db, visit=visit, public_url="http://x", actor=None)
    _device, device_token = tablets.pair_device(db, code=pairing.code)
    client.cookies.set("hcbench_tablet", device_token)
    assert client.get("/api/tablet/state").status_code == 200
    tablets.unpair_session(db, visit=visit, actor=None)
    assert client.get("/api/tablet/state").status_code == 401
