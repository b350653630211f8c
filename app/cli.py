"""The `hcbench` command line."""

from __future__ import annotations

import argparse
import getpass
import logging
import sys
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from app import __version__
from app.config import Settings, get_settings

if TYPE_CHECKING:
    from hcbench_robot.client import RobotClient


def _engine(settings: Settings):  # type: ignore[no-untyped-def]
    from app.db import make_engine

    return make_engine(settings.resolved_database_url)


def _read_password(args: argparse.Namespace, prompt: str) -> str:
    if args.password_stdin:
        password = sys.stdin.readline().rstrip("\n")
    else:
        if not sys.stdin.isatty():
            raise SystemExit("No terminal to prompt on: pass --password-stdin and pipe it in.")
        password = getpass.getpass(prompt)
        if getpass.getpass("Repeat: ") != password:
            raise SystemExit("The passwords differ; nothing changed.")
    if len(password) < 10:
        raise SystemExit("The password must have at least 10 characters; nothing changed.")
    return password


def cmd_version(args: argparse.Namespace, settings: Settings) -> int:
    print(f"hcbench {__version__}")
    return 0


def cmd_migrate(args: argparse.Namespace, settings: Settings) -> int:
    from app.db import downgrade_database, upgrade_database

    if args.downgrade:
        downgrade_database(settings.resolved_database_url, args.downgrade)
    else:
        upgrade_database(settings.resolved_database_url, args.revision)
    return 0


def cmd_create_user(args: argparse.Namespace, settings: Settings) -> int:
    from pydantic import ValidationError

    from app.db import session_scope
    from app.errors import DomainError
    from app.models.user import UserCreate
    from app.services.users import create_user

    password = _read_password(args, f"Password for {args.name}: ")
    try:
        user_create = UserCreate(
            username=args.name, role=args.role, password=password, full_name=args.full_name
        )
    except ValidationError as exc:
        raise SystemExit(f"Invalid account: {exc.errors()[0]['msg']}") from None
    with session_scope(_engine(settings)) as session:
        try:
            user = create_user(session, user_create=user_create)
        except DomainError as exc:
            raise SystemExit(exc.detail) from None
    print(f"Created {user.role} {user.username!r}.")
    return 0


def cmd_set_password(args: argparse.Namespace, settings: Settings) -> int:
    from app.db import session_scope
    from app.services.users import get_user_by_username, set_password

    password = _read_password(args, f"New password for {args.name}: ")
    with session_scope(_engine(settings)) as session:
        user = get_user_by_username(session, args.name)
        if user is None:
            raise SystemExit(f"No user named {args.name!r}.")
        set_password(session, user=user, password=password, actor=None)
    print(f"Password of {args.name!r} changed; their browsers are signed out.")
    return 0


def cmd_create_token(args: argparse.Namespace, settings: Settings) -> int:
    from app.db import session_scope
    from app.services.users import create_api_token, get_user_by_username

    with session_scope(_engine(settings)) as session:
        user = get_user_by_username(session, args.user)
        if user is None:
            raise SystemExit(f"No user named {args.user!r}; create it with `hcbench create-user`.")
        _token, secret = create_api_token(session, user=user, name=args.name)
    print(secret)
    return 0


def cmd_demo(args: argparse.Namespace, settings: Settings) -> int:
    from app.db import session_scope
    from app.services.demo import load_demo_study

    with session_scope(_engine(settings)) as session:
        study = load_demo_study(session, with_benchmark=True)
    print(
        "Loaded the demo study with 20 synthetic participants (marked synthetic), its "
        "imported replication, a simulation study and the benchmark carton-task."
        if study
        else "The demo study has data already; left as is."
    )
    return 0


def cmd_setup(args: argparse.Namespace, settings: Settings) -> int:
    """Migrate, create the first admin, and load the demo into an empty database."""
    from app.db import session_scope, upgrade_database
    from app.services.demo import database_is_empty, load_demo_study
    from app.services.users import ensure_admin

    upgrade_database(settings.resolved_database_url)
    with session_scope(_engine(settings)) as session:
        created = ensure_admin(session)
        if created is not None:
            user, password = created
            banner = "=" * 64
            print(
                f"\n{banner}\n  First start: an admin account was created.\n"
                f"  username: {user.username}\n  password: {password}\n"
                f"  This password is shown only once; write it down.\n"
                f"  (Lost it? `hcbench set-password {user.username}`)\n{banner}\n",
                flush=True,
            )
        if database_is_empty(session):
            load_demo_study(session, with_benchmark=True)
            print(
                "Loaded the demo study (20 synthetic participants) and the benchmark "
                "carton-task (a replication, a simulation study, dependence models).",
                flush=True,
            )
    return 0


def cmd_protocol_export(args: argparse.Namespace, settings: Settings) -> int:
    from app.db import session_scope
    from app.errors import DomainError
    from app.services.protocols import dump_document, export_document
    from app.services.studies import get_study

    with session_scope(_engine(settings)) as session:
        try:
            document = export_document(get_study(session, args.slug))
        except DomainError as exc:
            raise SystemExit(exc.detail) from None
    fmt = args.format or ("yaml" if (args.out or "").endswith((".yaml", ".yml")) else "json")
    text = dump_document(document, fmt)
    if args.out:
        Path(args.out).write_text(text, encoding="utf-8")
        print(f"Wrote {args.out} (sha256 {document['sha256']}).")
    else:
        sys.stdout.write(text)
    return 0


def cmd_protocol_import(args: argparse.Namespace, settings: Settings) -> int:
    from app.db import session_scope
    from app.errors import DomainError
    from app.services.protocols import parse_protocol_text
    from app.services.studies import create_study_with_protocol

    path = Path(args.file)
    if not path.is_file():
        raise SystemExit(f"No such file: {path}")
    with session_scope(_engine(settings)) as session:
        try:
            protocol = parse_protocol_text(path.read_bytes(), filename=path.name)
            study = create_study_with_protocol(
                session, slug=args.slug, protocol=protocol, actor=None
            )
        except DomainError as exc:
            raise SystemExit(exc.detail) from None
    print(f"Created study {study.slug!r} from {path} (protocol sha256 {protocol.sha256()}).")
    return 0


def cmd_protocol_templates(args: argparse.Namespace, settings: Settings) -> int:
    from app.services.protocols import template_names

    print("\n".join(template_names()))
    return 0


def cmd_export(args: argparse.Namespace, settings: Settings) -> int:
    """Write every dataset of a study (and its codebook) into a directory."""
    from app.db import session_scope
    from app.errors import DomainError
    from app.services import exports as export_service
    from app.services.studies import get_study

    engine = _engine(settings)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with session_scope(engine) as session:
        try:
            study = get_study(session, args.slug)
        except DomainError as exc:
            raise SystemExit(exc.detail) from None
    written = []
    targets = [(d, args.format) for d in export_service.DATASETS]
    for dataset, fmt in [*targets, ("codebook", "json"), ("codebook", "csv")]:
        file = export_service.export_file(engine, study, dataset, fmt)
        path = out / f"{dataset}.{fmt}"
        with path.open("wb") as handle:
            for chunk in file.chunks:
                handle.write(chunk)
        written.append(path.name)
    sha = file.headers["X-Protocol-SHA256"]
    print(f"Wrote {', '.join(written)} to {out} (protocol sha256 {sha}).")
    return 0


def cmd_stats(args: argparse.Namespace, settings: Settings) -> int:
    """Print a study's statistics: JSON, LaTeX tables or the HTML report."""
    import json

    from app.db import session_scope
    from app.errors import DomainError
    from app.services.statistics import study_report, study_statistics_for
    from app.services.studies import get_study

    filters = {
        "scenario": args.scenario,
        "include_aborted": args.include_aborted,
        "exclude_flagged": args.exclude_flagged,
    }
    with session_scope(_engine(settings)) as session:
        try:
            study = get_study(session, args.slug)
            if args.format == "json":
                text = json.dumps(study_statistics_for(session, study, **filters), indent=2) + "\n"
            else:
                text = study_report(session, study, args.format, **filters)
        except DomainError as exc:
            raise SystemExit(exc.detail) from None
    sys.stdout.write(text)
    return 0


def cmd_backup(args: argparse.Namespace, settings: Settings) -> int:
    from app.errors import DomainError
    from app.services.backup import backup_database

    try:
        print(backup_database(settings.resolved_database_url, Path(args.out)))
    except DomainError as exc:
        raise SystemExit(exc.detail) from None
    return 0


def cmd_restore(args: argparse.Namespace, settings: Settings) -> int:
    from app.errors import DomainError
    from app.services.backup import restore_database

    try:
        print(restore_database(settings.resolved_database_url, Path(args.file), force=args.force))
    except DomainError as exc:
        raise SystemExit(exc.detail) from None
    return 0


def cmd_ros_import(args: argparse.Namespace, settings: Settings) -> int:
    """Import a recorded run (rosbag2) as a trial's summary and print its metrics."""
    from app.db import session_scope
    from app.errors import DomainError
    from app.services.ros_bags import import_bag

    bag = Path(args.bag)
    if not bag.exists():
        raise SystemExit(f"No such file or directory: {bag}")
    with session_scope(_engine(settings)) as session:
        try:
            result = import_bag(
                session,
                trial_id=args.trial,
                bag=bag,
                filename=bag.name,
                window=args.window,
                replace=args.replace,
                actor="cli:ros-import",
            )
        except DomainError as exc:
            raise SystemExit(exc.detail) from None
    where = (
        f"assigned to trial {result.trial_id}"
        if result.status == "assigned"
        else f"{result.status}: {result.status_reason}"
    )
    print(f"{result.outcome.capitalize()} as summary #{result.summary_id}, {where}.")
    if result.window_note:
        print(f"Window: {result.window_note}.")
    print(f"duration_s {result.duration_s:.3f}  path_length_m {result.path_length_m:.3f}")
    for name, metric in result.metrics.items():
        shown = f"{metric.value:.4f}" if metric.value is not None else f"- ({metric.reason})"
        print(f"{name} {shown}")
    return 0


def _warm_up(settings: Settings) -> None:
    """Import the statistics stack, then compute the results pages opened first."""
    import analysis.html_report  # noqa: F401  (the statistics, plotly and pingouin with it)
    from app.db import make_engine
    from app.heap import freeze_startup_heap
    from app.services.results import warm_results_views

    # The app was built before this thread started; with the statistics stack imported too,
    # what is alive now lives as long as the process (app/heap.py).
    freeze_startup_heap()
    if settings.warm_results_views <= 0:
        return
    # An engine of its own: the app's is made in its lifespan, and this thread only reads.
    engine = make_engine(settings.resolved_database_url)
    try:
        warmed = warm_results_views(engine, studies=settings.warm_results_views)
    finally:
        engine.dispose()
    if warmed:
        logging.getLogger("hcbench").info("results computed for %s", ", ".join(warmed))


#: Seconds `hcbench serve` gives requests in flight to finish once asked to stop.
SHUTDOWN_GRACE_S = 5


def cmd_serve(args: argparse.Namespace, settings: Settings) -> int:
    import uvicorn

    from app.heap import tune_collector
    from app.http_server import MAX_REQUEST_HEAD_BYTES, timed_h11_protocol
    from app.logs import log_config
    from app.main import create_app
    from app.services.tablets import pairing_address_warning

    if args.host:
        settings.host = args.host
    if args.port:
        settings.port = args.port
    print(f"hcbench {__version__} serving on http://{settings.host}:{settings.port}", flush=True)
    # Said here too, before the first participant arrives: the console repeats it on pairing.
    warning = pairing_address_warning(settings.resolved_public_url)
    print(f"Tablets: {warning or 'open ' + settings.resolved_public_url + '/tablet'}", flush=True)
    # The statistics stack (pandas, pingouin, plotly) takes a second or two to import, and a
    # study's results about as long to compute: do both now, beside startup, rather than in
    # the first results page a user opens.
    tune_collector()
    app = create_app(settings)
    threading.Thread(target=_warm_up, args=(settings,), name="warm-up", daemon=True).start()
    uvicorn.run(
        app,
        host=settings.host,
        port=settings.port,
        log_level=settings.log_level,
        log_config=log_config(),
        proxy_headers=False,
        # uvicorn has no timeout for a request head or a stalled body: app/http_server.py.
        http=timed_h11_protocol(
            header_timeout_s=settings.http_header_timeout_s,
            body_idle_s=settings.http_body_idle_s,
        ),
        timeout_keep_alive=settings.http_keep_alive_s,
        h11_max_incomplete_event_size=MAX_REQUEST_HEAD_BYTES,
        # A console or dashboard left open holds an event stream that never ends by itself:
        # without a limit uvicorn's graceful shutdown waits for it forever (systemctl stop,
        # docker stop would hang). After this, open streams are closed; browsers reconnect.
        timeout_graceful_shutdown=SHUTDOWN_GRACE_S,
    )
    return 0


def _robot_endpoints(args: argparse.Namespace, settings: Settings) -> list[str]:
    """Where a robot connects: --connect, else the server's connect or listen endpoints."""
    from hcbench_robot.cli import split_endpoints

    if args.connect:
        return split_endpoints(args.connect)
    return list(settings.zenoh_connect or settings.zenoh_listen)


def _robot_client(args: argparse.Namespace, settings: Settings) -> tuple[RobotClient, list[str]]:
    """A (not yet opened) RobotClient for --robot, and the endpoints it will connect to."""
    from hcbench_robot.cli import make_client, security_from_args

    endpoints = _robot_endpoints(args, settings)
    client = make_client(
        args.robot,
        prefix=settings.zenoh_prefix,
        mode=args.mode,
        endpoints=endpoints,
        security=security_from_args(args),
    )
    return client, endpoints


def cmd_robot_publish(args: argparse.Namespace, settings: Settings) -> int:
    """Publish one summary file on a robot's key and print what the server made of it."""
    import json
    import uuid
    from pathlib import Path

    path = Path(args.file)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise SystemExit(f"Cannot read {path}: {exc.strerror}.") from None
    if args.new_id:
        try:
            document = json.loads(data)
        except ValueError as exc:
            raise SystemExit(f"--new-id needs a JSON file; {path} is not JSON: {exc}") from None
        document["message_id"] = str(uuid.uuid4())
        data = json.dumps(document).encode()
    from hcbench_robot.cli import connected

    client, endpoints = _robot_client(args, settings)
    with connected(client, endpoints):
        key = client.keys.key(args.robot, "summary")
        if not client.wait_for_server(args.timeout):
            raise SystemExit(
                f"No hcbench server subscribes to {key} via {endpoints} within {args.timeout} s: "
                "is it running with HCBENCH_ZENOH_ENABLED=true, and is --connect right?"
            )
        ack = client.publish_summary(data, timeout_s=args.timeout)
    if ack is None:
        print(f"Published on {key}, but the server sent no ack within {args.timeout} s.")
        return 1
    if ack.outcome == "rejected":
        print(f"Rejected (kept as a dead letter): {ack.reason}")
        return 1
    where = f"assigned to trial {ack.trial_id}" if ack.trial_id else f"unassigned: {ack.reason}"
    print(f"{ack.outcome.capitalize()} as summary #{ack.summary_id}, {where}.")
    return 0


def cmd_robot_sim(args: argparse.Namespace, settings: Settings) -> int:
    """`hcbench-robot sim`, connecting where the server's settings say the bus is."""
    from hcbench_robot.cli import run_sim

    return run_sim(args, prefix=settings.zenoh_prefix, endpoints=_robot_endpoints(args, settings))


def cmd_zenoh_router_config(args: argparse.Namespace, settings: Settings) -> int:
    """Write a Zenoh router's configuration, access control and fresh credentials."""
    from pathlib import Path

    from app.zenoh_router import write_router_files
    from hcbench_robot.cli import split_endpoints
    from hcbench_wire.zenoh_config import SERVER_USERNAME, RouterTls

    tls_files = (args.tls_ca, args.tls_cert, args.tls_key)
    if any(tls_files) and not all(tls_files):
        raise SystemExit("TLS needs all three of --tls-ca, --tls-cert and --tls-key.")
    tls = RouterTls(args.tls_ca, args.tls_cert, args.tls_key, args.mtls) if all(tls_files) else None
    try:
        files = write_router_files(
            Path(args.out),
            robot_ids=split_endpoints(args.robots),
            prefix=settings.zenoh_prefix,
            listen=split_endpoints(args.listen),
            router_dir=args.router_dir,
            robot_connect=args.robot_connect,
            tls=tls,
        )
    except ValueError as exc:
        raise SystemExit(f"{exc}.") from None
    robots = [user for user in files.passwords if user != SERVER_USERNAME]
    print(f"Wrote {files.router_config} (zenohd -c it), usrpwd.txt, server.password and")
    print(f"robots/{{id}}.password and robots/{{id}}.json5 for {', '.join(robots)} (all 0600).")
    print(
        f"Server: HCBENCH_ZENOH_USERNAME={SERVER_USERNAME} and HCBENCH_ZENOH_PASSWORD from "
        f"{files.directory / 'server.password'}; each robot connects as its robot id."
    )
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="hcbench", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def add(name: str, func: Callable[..., int], help: str) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help, description=help)
        p.set_defaults(func=func)
        return p

    p = add("serve", cmd_serve, "serve the web app and API")
    p.add_argument("--host", help="address to bind (default 127.0.0.1)")
    p.add_argument("--port", type=int, help="port (default 8000)")

    p = add("migrate", cmd_migrate, "apply database migrations")
    p.add_argument("--revision", default="head", help="target revision (default head)")
    p.add_argument("--downgrade", metavar="REV", help="downgrade to REV instead (e.g. base)")

    p = add("create-user", cmd_create_user, "create an account")
    p.add_argument("name")
    p.add_argument("--role", required=True, choices=["admin", "experimenter", "viewer"])
    p.add_argument("--full-name", default="")
    p.add_argument("--password-stdin", action="store_true", help="read the password from stdin")

    p = add("set-password", cmd_set_password, "set an account's password")
    p.add_argument("name")
    p.add_argument("--password-stdin", action="store_true", help="read the password from stdin")

    p = add("create-token", cmd_create_token, "create a personal API token and print it")
    p.add_argument("user")
    p.add_argument("--name", default="cli", help="a label to recognise the token by")

    protocol = sub.add_parser("protocol", help="export or import study protocols")
    protocol_sub = protocol.add_subparsers(dest="protocol_command", required=True, metavar="ACTION")
    p = protocol_sub.add_parser("export", help="write a study's protocol (with its SHA-256)")
    p.set_defaults(func=cmd_protocol_export)
    p.add_argument("slug")
    p.add_argument("--out", help="file to write (default: standard output)")
    p.add_argument("--format", choices=["json", "yaml"], help="default: from --out, else json")
    p = protocol_sub.add_parser("import", help="create a study from a protocol file")
    p.set_defaults(func=cmd_protocol_import)
    p.add_argument("file", help="a JSON or YAML protocol document")
    p.add_argument("--slug", required=True, help="slug of the new study")
    p = protocol_sub.add_parser("templates", help="list the built-in templates")
    p.set_defaults(func=cmd_protocol_templates)

    p = add("export", cmd_export, "write a study's datasets and codebook into a directory")
    p.add_argument("slug")
    p.add_argument("--out", required=True, metavar="DIR", help="directory to write (created)")
    p.add_argument("--format", choices=["csv", "parquet"], default="csv")

    p = add("stats", cmd_stats, "print a study's statistics (JSON, LaTeX tables or HTML report)")
    p.add_argument("slug")
    p.add_argument("--format", choices=["json", "latex", "html"], default="json")
    p.add_argument("--scenario", help="only the condition trials of this scenario")
    p.add_argument("--include-aborted", action="store_true", help="keep aborted visits")
    p.add_argument("--exclude-flagged", action="store_true", help="drop flagged questionnaires")

    p = add("backup", cmd_backup, "write a consistent copy of the database (safe while serving)")
    p.add_argument("out", help="the backup file to write")
    p = add("restore", cmd_restore, "replace the database with a backup (stop the server first)")
    p.add_argument("file", help="a file made by `hcbench backup`")
    p.add_argument("--force", action="store_true", help="replace an existing database")

    p = add("ros-import", cmd_ros_import, "import a trial's rosbag2 and print its metrics")
    p.add_argument("bag", metavar="BAG", help="the bag directory, a zip of it, or one .mcap file")
    p.add_argument("--trial", required=True, type=int, metavar="ID", help="the trial it recorded")
    p.add_argument(
        "--window",
        choices=["auto", "trial", "bag"],
        default="auto",
        help="trial: poses stamped within the trial's start and stop; bag: the whole bag; "
        "auto (default): the trial's part if it has poses, else the whole bag",
    )
    p.add_argument(
        "--replace", action="store_true", help="the trial's current summary goes back to unassigned"
    )

    p = add("robot-publish", cmd_robot_publish, "publish one robot summary file and print the ack")
    p.add_argument("file", metavar="FILE.json", help="an hcbench.robot-summary/1 document")
    p.add_argument("--robot", required=True, metavar="ID", help="publish on this robot's key")
    p.add_argument("--new-id", action="store_true", help="give it a fresh message_id first")
    p.add_argument("--timeout", type=float, default=10.0, help="seconds to wait (default 10)")
    _add_bus_options(p)

    p = add("robot-sim", cmd_robot_sim, "run a simulated robot that obeys the console")
    # Imported only now: the robot side's options live with it (hcbench_robot.cli is small;
    # the client and the simulation load only when `robot-sim` runs).
    from hcbench_robot.cli import add_sim_arguments

    add_sim_arguments(p)
    _add_bus_options(p)

    p = add(
        "zenoh-router-config",
        cmd_zenoh_router_config,
        "write a Zenoh router's config with access control and random credentials",
    )
    p.add_argument("--robots", required=True, metavar="IDS", help="comma-separated robot ids")
    p.add_argument("--out", required=True, metavar="DIR", help="directory to write (0700)")
    p.add_argument(
        "--listen",
        default="tcp/0.0.0.0:7447",
        metavar="ENDPOINTS",
        help="the router's endpoints (default tcp/0.0.0.0:7447; tls/0.0.0.0:7447 with --tls-*)",
    )
    p.add_argument(
        "--router-dir",
        metavar="DIR",
        help="where the router reads --out from (default --out; docker-compose: "
        "/etc/hcbench-zenoh)",
    )
    p.add_argument(
        "--robot-connect",
        default="tcp/127.0.0.1:7447",
        metavar="ENDPOINT",
        help="the endpoint written into robots/{id}.json5 (default tcp/127.0.0.1:7447)",
    )
    p.add_argument("--tls-ca", metavar="FILE", help="CA file, as the router sees it")
    p.add_argument("--tls-cert", metavar="FILE", help="the router's certificate file")
    p.add_argument("--tls-key", metavar="FILE", help="the router's private key file")
    p.add_argument("--mtls", action="store_true", help="require client certificates (mTLS)")

    add("demo", cmd_demo, "load the demo study with 20 synthetic participants")
    add("setup", cmd_setup, "migrate, create the first admin, load the demo if empty")
    add("version", cmd_version, "print the version")
    return parser


def _add_bus_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--connect",
        metavar="ENDPOINTS",
        help="comma-separated Zenoh endpoints (default: the server's, tcp/127.0.0.1:7447)",
    )
    parser.add_argument("--mode", choices=["peer", "client"], default="peer")
    from hcbench_robot.cli import add_security_arguments

    add_security_arguments(parser)


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args, get_settings()) or 0)


if __name__ == "__main__":
    sys.exit(main())
