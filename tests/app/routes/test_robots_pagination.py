"""GET /api/robots in pages: limit, offset, the total in X-Total-Count, one robot by id, and
a listing whose number of queries does not grow with the number of robots."""

from __future__ import annotations

from collections.abc import Iterator
from datetime import timedelta

import pytest
import sqlalchemy as sa
from fastapi.testclient import TestClient
from sqlmodel import Session

from app.models import Robot, TrialStatus
from app.services.robots import robots_page
from hcbench_wire.clock import utcnow
from tests import factories


def register(db: Session, robot_ids: list[str]) -> None:
    at = utcnow()
    db.add_all(Robot(robot_id=r, first_seen_at=at, last_seen_at=at) for r in robot_ids)
    db.commit()


def robots(client: TestClient, headers: dict[str, str], **params: object) -> tuple[list, int]:
    answer = client.get("/api/robots", headers=headers, params=params)
    assert answer.status_code == 200, answer.text
    return answer.json(), int(answer.headers["X-Total-Count"])


def test_the_robots_are_listed_in_pages_by_id_with_the_total(
    client: TestClient, db: Session, viewer_headers: dict[str, str]
) -> None:
    register(db, [f"bot-{n:03d}" for n in range(250)])
    # Also listed without a registry row: named by a protocol, and running a trial.
    study = factories.make_carton_study(db, robot_id="zz-expected")
    factories.make_trial(db, study, status=TrialStatus.running, robot_id="zz-running")
    every_id = sorted([f"bot-{n:03d}" for n in range(250)] + ["zz-expected", "zz-running"])

    first, total = robots(client, viewer_headers)
    assert total == 252
    assert [r["robot_id"] for r in first] == every_id[:100]  # the default page is 100

    seen = []
    for offset in range(0, 300, 70):
        page, total = robots(client, viewer_headers, limit=70, offset=offset)
        assert total == 252
        seen.extend(r["robot_id"] for r in page)
    assert seen == every_id  # every robot once, in order

    last, _ = robots(client, viewer_headers, limit=5, offset=250)
    assert [r["robot_id"] for r in last] == ["zz-expected", "zz-running"]
    assert last[0]["expected_by"] == [study.slug] and last[0]["last_seen_at"] is None
    assert last[1]["current_trial"]["study"] == study.slug
    assert robots(client, viewer_headers, offset=252) == ([], 252)


def test_one_robot_is_asked_for_by_id(
    client: TestClient, db: Session, viewer_headers: dict[str, str]
) -> None:
    register(db, [f"bot-{n:04d}" for n in range(1200)])
    (robot,), total = robots(client, viewer_headers, robot="bot-1150")
    assert (robot["robot_id"], total) == ("bot-1150", 1)
    assert robots(client, viewer_headers, robot="nobody") == ([], 0)


@pytest.mark.parametrize(
    ("params", "words"),
    [
        ({"limit": 0}, "limit: Input should be greater than or equal to 1"),
        ({"limit": 1001}, "limit: Input should be less than or equal to 1000"),
        ({"limit": "all"}, "limit: Input should be a valid integer"),
        ({"offset": -1}, "offset: Input should be greater than or equal to 0"),
    ],
)
def test_a_bad_limit_or_offset_is_refused_with_what_to_send(
    client: TestClient, viewer_headers: dict[str, str], params: dict[str, object], words: str
) -> None:
    answer = client.get("/api/robots", headers=viewer_headers, params=params)
    assert answer.status_code == 422
    assert words in answer.json()["detail"]


@pytest.fixture
def statements(engine: sa.Engine) -> Iterator[list[str]]:
    """The SQL statements run on the engine while the test runs."""
    seen: list[str] = []

    def note(_conn, _cursor, statement, *_args) -> None:  # type: ignore[no-untyped-def]
        seen.append(statement)

    sa.event.listen(engine, "before_cursor_execute", note)
    yield seen
    sa.event.remove(engine, "before_cursor_execute", note)


def test_the_listing_runs_the_same_few_queries_for_3_or_300_robots(
    db: Session, statements: list[str]
) -> None:
    def queries_for_a_page() -> int:
        db.expire_all()
        statements.clear()
        page = robots_page(db, now=utcnow(), offline_after_s=10, limit=1000)
        assert page.total == len(page.items)
        return len(statements)

    study = factories.make_carton_study(db, robot_id="bot-0000")
    factories.make_trial(db, study, status=TrialStatus.running, robot_id="bot-0001")
    register(db, ["bot-0002"])
    few = queries_for_a_page()
    register(db, [f"bot-{n:04d}" for n in range(3, 300)])
    many = queries_for_a_page()
    assert few == many <= 5


def test_online_and_offline_are_as_before(db: Session) -> None:
    now = utcnow()
    db.add_all(
        [
            Robot(robot_id="fresh", last_seen_at=now, last_channel="telemetry"),
            Robot(robot_id="stale", last_seen_at=now - timedelta(seconds=30)),
            Robot(robot_id="gone", last_seen_at=now, last_channel="disconnected"),
        ]
    )
    db.commit()
    page = robots_page(db, now=now, offline_after_s=10)
    assert {r.robot_id: r.online for r in page.items} == {
        "fresh": True,
        "gone": False,
        "stale": False,
    }
