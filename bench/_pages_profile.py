"""Where a page's or listing's CPU goes: per-request CPU, statements and a cProfile, in-process.

``python -m bench._pages_profile [N] [NAME ...]`` fills a SQLite study of N participants the way
``bench/pages.py`` does, then drives the real app (middleware, dependencies, routes, templates)
through ASGI in this process, each page and listing of ``bench.pages.targets`` (or those NAMEs):
two warm-up requests, then ``REQUESTS`` timed by ``time.process_time`` (this process's CPU, no
profiler), the statements of each request counted by a SQLAlchemy listener, and ``--profile``
prints the top of a cProfile of them. FastAPI's thread-pool hop is replaced by a direct call (as
in ``bench/_submit_profile.py``) so that cProfile sees sync endpoints; the in-process httpx
client's own CPU is included, so compare before with after, not with the HTTP bench.
"""

from __future__ import annotations

import asyncio
import cProfile
import io
import json
import os
import pstats
import shutil
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any

import httpx
import sqlalchemy as sa

REQUESTS = 5
WARM_UP = 2


def _prepare(data_dir: Path, n: int) -> tuple[str, str, int]:
    """(database url, API token, a visit id) of a fresh study of ``n`` participants.

    With ``BENCH_PROFILE_CACHE`` set to a folder, the filled database is kept there and copied
    on later runs (filling 2,000 participants takes minutes; the pages only read it).
    """
    from app.db import upgrade_database

    cache = os.environ.get("BENCH_PROFILE_CACHE")
    if cache:
        kept = Path(cache) / f"pages-{n}"
        if not (kept / "done").exists():
            kept.mkdir(parents=True, exist_ok=True)
            made = _fill(kept, n)
            (kept / "done").write_text(json.dumps(made))
        shutil.copy(kept / "hcbench.sqlite3", data_dir / "hcbench.sqlite3")
        _url, token, visit = json.loads((kept / "done").read_text())
        url = f"sqlite:///{data_dir / 'hcbench.sqlite3'}"
        upgrade_database(url)  # a kept database may predate a newer migration
        return url, token, visit
    return _fill(data_dir, n)


def _fill(data_dir: Path, n: int) -> tuple[str, str, int]:
    from sqlmodel import Session, col, select

    from analysis.synthetic import synthetic_study
    from app.db import make_engine, upgrade_database
    from app.models import StudySession
    from app.models.study import StudyCreate
    from app.models.user import UserCreate
    from app.services.frame_writer import write_synthetic_study
    from app.services.studies import create_study
    from app.services.users import create_api_token, create_user
    from bench.pages import PASSWORD, SLUG, USER

    url = f"sqlite:///{data_dir / 'hcbench.sqlite3'}"
    upgrade_database(url)
    engine = make_engine(url)
    with Session(engine) as session:
        record = create_study(
            session, study_create=StudyCreate(slug=SLUG, template="carton-task"), actor=None
        )
        write_synthetic_study(session, study=record, generated=synthetic_study(n, seed=7))
        user = create_user(
            session,
            user_create=UserCreate(username=USER, password=PASSWORD, role="experimenter"),
        )
        _token, secret = create_api_token(session, user=user, name="bench-profile")
        session.commit()
        visit = session.exec(select(StudySession.id).order_by(col(StudySession.id))).first()
    engine.dispose()
    return url, secret, visit or 1


def profile(n: int, names: list[str], with_profile: bool) -> list[dict[str, Any]]:
    from app.config import Settings
    from app.main import create_app
    from bench._submit_profile import _inline_threadpool
    from bench.pages import targets

    with tempfile.TemporaryDirectory(prefix="hcbench-pages-profile-") as tmp:
        data_dir = Path(tmp)
        url, token, visit = _prepare(data_dir, n)
        settings = Settings(
            data_dir=data_dir,
            database_url=url,
            secret_key="bench-profile-secret-key-0123456789-abcdefghijkl",
            zenoh_enabled=False,
            log_level="error",
        )
        app = create_app(settings)
        _inline_threadpool()
        chosen = [(name, path) for name, path in targets(visit) if not names or name in names]

        async def drive() -> list[dict[str, Any]]:
            rows = []
            async with app.router.lifespan_context(app):
                engine: sa.Engine = app.state.engine
                current: Counter[str] = Counter()

                def count(_conn: Any, _cursor: Any, statement: str, *_args: Any) -> None:
                    current[statement.split(None, 1)[0].upper()] += 1

                sa.event.listen(engine, "before_cursor_execute", count)
                async with httpx.AsyncClient(
                    transport=httpx.ASGITransport(app=app),
                    base_url="http://127.0.0.1",
                    headers={"Authorization": f"Bearer {token}"},
                ) as client:
                    for name, path in chosen:
                        for _ in range(WARM_UP):
                            await _get(client, path)
                        current.clear()
                        started = time.process_time()
                        for _ in range(REQUESTS):
                            answer = await _get(client, path)
                        cpu_ms = (time.process_time() - started) * 1000 / REQUESTS
                        statements = sum(current.values()) / REQUESTS
                        top = ""
                        if with_profile:
                            profiler = cProfile.Profile(time.process_time)
                            profiler.enable()
                            for _ in range(REQUESTS):
                                await _get(client, path)
                            profiler.disable()
                            text = io.StringIO()
                            stats = pstats.Stats(profiler, stream=text)
                            stats.sort_stats("cumulative").print_stats(r"app/|jinja|json", 30)
                            stats.sort_stats("tottime").print_stats(15)
                            top = text.getvalue()
                        rows.append(
                            {
                                "name": name,
                                "cpu_ms": round(cpu_ms, 1),
                                "statements": statements,
                                "kb": round(len(answer.content) / 1000, 1),
                                "top": top,
                            }
                        )
            return rows

        return asyncio.run(drive())


async def _get(client: httpx.AsyncClient, path: str) -> httpx.Response:
    answer = await client.get(path)
    if answer.status_code != 200:
        raise RuntimeError(f"GET {path}: {answer.status_code} {answer.text[:300]}")
    return answer


if __name__ == "__main__":
    args = sys.argv[1:]
    with_profile = "--profile" in args
    args = [a for a in args if a != "--profile"]
    n = int(args[0]) if args else 20
    for row in profile(n, args[1:], with_profile):
        top = row.pop("top")
        print(
            f"{row['name']:<28} {row['cpu_ms']:>8.1f} ms CPU {row['statements']:>6.1f} "
            f"statements {row['kb']:>7.1f} KB"
        )
        if top:
            print(top)
