"""POST /api/trials/{id}/rosbag: a recorded run (rosbag2) becomes the trial's summary (issue 15).

The fixture bag is a short robot-sim run written as ROS traffic (hcbench_ros.sim.ros_messages:
odometry at 50 Hz in the odom frame under a rotated map->odom tf, people in the map frame, a
navigation goal executing -> succeeded) by hcbench_ros.bag.write_bag, built once per test
process. What the server makes of it is checked against analysis.rcm.summarize_trajectory of the
motion itself (hcbench_ros.sim.sim_trajectory: the exact map-frame poses the odometry encodes),
not against the bag reader.
"""

from __future__ import annotations

import atexit
import functools
import io
import shutil
import tempfile
import zipfile
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlmodel import Session, select

from analysis.rcm import METRICS, summarize_trajectory
from app.main import create_app
from app.models import AuditEvent, RobotSummary, Study, SummaryStatus, Trial, TrialStatus
from app.services.robot_context import study_parameters
from tests import factories

# Storing is tested on every backend by the first test; the window, the refusals and the body
# limit happen before (or apart from) the database, so they run on SQLite only.
sqlite_only = pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)

T0_S = 1_700_000_000.0
"""The fixture run's first stamp (2023-11-14T22:13:20Z): long before the test's wall clock."""


@dataclass(frozen=True)
class RecordedRun:
    """A fixture bag in its three forms, and the motion it records."""

    directory: Path
    zip_bytes: bytes
    mcap_bytes: bytes
    sqlite3_zip_bytes: bytes
    """The same messages in rosbag2's sqlite3 storage (a .db3 and metadata.yaml), zipped."""
    trajectory: dict[str, Any]
    duration_s: float


def _zip_directory(directory: Path) -> bytes:
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        for path in sorted(directory.rglob("*")):
            archive.write(path, path.relative_to(directory.parent).as_posix())
    return out.getvalue()


@functools.cache
def recorded_run() -> RecordedRun:
    """A ~8 s carton-task run (a person crossing near the robot) as a bag: built once per process.

    The bag directory is ~350 KB (50 Hz odometry), its zip ~30 KB; building it takes ~0.5 s.
    """
    from hcbench_robot.sim.kinematics import CartonTaskSim, SimTask
    from hcbench_ros.bag import write_bag
    from hcbench_ros.config import RosRobot
    from hcbench_ros.sim import ros_messages, sim_trajectory

    task = SimTask(
        waypoints={
            "RS": (0.5, 0.5),
            "R1": (1.3, 0.5),
            "R2": (1.3, 1.3),
            "HS": (2.2, 1.0),
            "H1": (1.3, 0.9),
            "H2": (2.2, 1.0),
        },
        room=(3.0, 3.0),
        v_max_mps=0.5,
        a_max_mps2=1.0,
        round_trips=1,
        cartons=1,
        profile="MB",  # drives on into the person's social and hazard zones (no contact)
    )
    result = CartonTaskSim(task).run()
    root = Path(tempfile.mkdtemp(prefix="hcbench-rosbag-fixture-"))
    atexit.register(shutil.rmtree, root, True)
    traffic = ros_messages(result, RosRobot(), t0_s=T0_S)
    directory = write_bag(root / "trial-run", traffic)
    db3_bag = write_bag(root / "sqlite3" / "trial-run", traffic, storage="sqlite3")
    (mcap,) = directory.glob("*.mcap")
    trajectory = sim_trajectory(result)
    return RecordedRun(
        directory=directory,
        zip_bytes=_zip_directory(directory),
        mcap_bytes=mcap.read_bytes(),
        sqlite3_zip_bytes=_zip_directory(db3_bag),
        trajectory=trajectory,
        duration_s=trajectory["robot"][-1][0] - trajectory["robot"][0][0],
    )


def robot_trial(
    db: Session, *, within_the_bag: bool = True, status: TrialStatus = TrialStatus.completed
) -> tuple[Study, Trial]:
    """A robot trial of a visit; its start and stop bracket the bag's stamps (or are now)."""
    study = factories.make_carton_study(db)
    visit = factories.make_visit(db, study)
    trial = factories.make_trial(db, study, visit=visit, status=status)
    if within_the_bag:
        start = datetime.fromtimestamp(T0_S, UTC)
        trial.started_at = start - timedelta(seconds=1)
        trial.ended_at = start + timedelta(seconds=recorded_run().duration_s + 1)
        db.add(trial)
        db.commit()
    return study, trial


def upload(
    client: TestClient,
    trial_id: int,
    data: bytes,
    headers: dict[str, str],
    *,
    name: str = "run.zip",
    **params: str,
) -> Any:
    return client.post(
        f"/api/trials/{trial_id}/rosbag",
        files={"bag": (name, data, "application/octet-stream")},
        params=params,
        headers=headers,
    )


def expected_figures(study: Study) -> Any:
    """The figures of the recorded motion, computed without the bag (the JSON path's way)."""
    parameters = study_parameters(study)
    run = recorded_run()
    return summarize_trajectory(
        run.trajectory["robot"],
        run.trajectory["people"],
        d_safe=parameters.d_safe_m,
        d_social=parameters.d_social_m,
    )


def test_a_zipped_bag_becomes_the_trials_summary_once(
    client: TestClient, db: Session, experimenter_headers: dict[str, str]
) -> None:
    study, trial = robot_trial(db)
    response = upload(client, trial.id, recorded_run().zip_bytes, experimenter_headers)
    assert response.status_code == 201, response.text
    body = response.json()
    assert body["outcome"] == "stored" and body["status"] == "assigned"
    assert body["trial_id"] == trial.id and body["window"] == "trial"
    assert set(body["metrics"]) == set(METRICS)
    # Reference: analysis.rcm.summarize_trajectory of the motion the bag records (sim_trajectory).
    expected = expected_figures(study)
    assert abs(body["duration_s"] - expected.duration_s) <= 1e-9
    assert abs(body["path_length_m"] - expected.path_length_m) <= 1e-9
    summary = db.get(RobotSummary, body["summary_id"])
    assert summary is not None and summary.trial_id == trial.id
    assert summary.computed is not None  # recomputed by the server like a bus summary
    (person,) = summary.computed["people"]
    (reference,) = expected.people
    # The person comes within d_social and d_safe: the zone figures are exercised.
    assert person["social_time_s"] > 0 and person["hazard_time_s"] > 0
    for name in ("social_time_s", "hazard_time_s", "min_distance_m"):
        assert abs(person[name] - getattr(reference, name)) <= 1e-9, name
    topics = {t["topic"]: t["messages"] for t in body["topics"]}
    assert topics["/odom"] == len(recorded_run().trajectory["robot"])
    # The six metrics are those GET .../metrics gives for the trial.
    metrics = client.get(
        f"/api/studies/{study.slug}/trials/{trial.id}/metrics", headers=experimenter_headers
    ).json()
    assert metrics["summary_id"] == body["summary_id"]
    assert metrics["metrics"] == body["metrics"]
    audit = db.exec(select(AuditEvent).where(AuditEvent.action == "trial.rosbag_import")).one()
    assert audit.after["bag_sha256"] == body["bag_sha256"]

    # The same bag again: nothing new, the first summary answers.
    again = upload(client, trial.id, recorded_run().zip_bytes, experimenter_headers)
    assert again.status_code == 200, again.text
    assert again.json()["outcome"] == "duplicate"
    assert again.json()["summary_id"] == body["summary_id"]
    assert len(db.exec(select(RobotSummary)).all()) == 1

    # Another recording (the lone .mcap) for the trial: refused unless replace=true.
    mcap = recorded_run().mcap_bytes
    taken = upload(client, trial.id, mcap, experimenter_headers, name="run.mcap")
    assert taken.status_code == 409
    assert f"already has summary #{body['summary_id']}; send replace=true" in taken.json()["detail"]
    replaced = upload(client, trial.id, mcap, experimenter_headers, name="run.mcap", replace="true")
    assert replaced.status_code == 201, replaced.text
    assert replaced.json()["status"] == "assigned"
    assert abs(replaced.json()["duration_s"] - expected.duration_s) <= 1e-9
    db.expire_all()
    first = db.get(RobotSummary, body["summary_id"])
    assert first is not None and first.status == SummaryStatus.unassigned
    assert f"replaced on trial {trial.id}" in (first.status_reason or "")


@sqlite_only
def test_a_zipped_sqlite3_bag_gives_the_same_summary(
    client: TestClient, db: Session, experimenter_headers: dict[str, str]
) -> None:
    study, trial = robot_trial(db)
    response = upload(client, trial.id, recorded_run().sqlite3_zip_bytes, experimenter_headers)
    assert response.status_code == 201, response.text
    body = response.json()
    assert body["status"] == "assigned" and body["window"] == "trial"
    # Reference: analysis.rcm.summarize_trajectory of the motion the bag records.
    expected = expected_figures(study)
    assert abs(body["duration_s"] - expected.duration_s) <= 1e-9
    assert abs(body["path_length_m"] - expected.path_length_m) <= 1e-9
    topics = {t["topic"]: t["messages"] for t in body["topics"]}
    assert topics["/odom"] == len(recorded_run().trajectory["robot"])


@sqlite_only
def test_a_bag_stamped_outside_the_trial_takes_the_whole_bag_and_says_so(
    client: TestClient, db: Session, experimenter_headers: dict[str, str]
) -> None:
    study, trial = robot_trial(db, within_the_bag=False, status=TrialStatus.running)
    only_trial = upload(
        client, trial.id, recorded_run().zip_bytes, experimenter_headers, window="trial"
    )
    assert only_trial.status_code == 422
    detail = only_trial.json()["detail"]
    assert "Fewer than two robot poses fall within trial" in detail
    assert "2023-11-14T22:13:20+00:00" in detail and "send window=bag" in detail

    response = upload(client, trial.id, recorded_run().zip_bytes, experimenter_headers)
    assert response.status_code == 201, response.text
    body = response.json()
    assert body["window"] == "bag" and "the whole bag was taken" in body["window_note"]
    assert abs(body["duration_s"] - expected_figures(study).duration_s) <= 1e-9


COMPRESSED_METADATA = b"""rosbag2_bagfile_information:
  version: 9
  storage_identifier: mcap
  compression_format: zstd
  compression_mode: FILE
"""


def _zip(members: dict[str, bytes], compression: int = zipfile.ZIP_DEFLATED) -> bytes:
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", compression=compression) as archive:
        for name, data in members.items():
            archive.writestr(name, data)
    return out.getvalue()


@sqlite_only
def test_refusals_say_what_to_do(
    client: TestClient,
    db: Session,
    experimenter_headers: dict[str, str],
    viewer_headers: dict[str, str],
) -> None:
    study, trial = robot_trial(db)
    bag = recorded_run().zip_bytes
    assert (
        client.post(f"/api/trials/{trial.id}/rosbag", files={"bag": ("b", bag)}).status_code == 401
    )
    forbidden = upload(client, trial.id, bag, viewer_headers)
    assert forbidden.status_code == 403 and "experimenter role" in forbidden.json()["detail"]
    missing = upload(client, 999_999, bag, experimenter_headers)
    assert missing.status_code == 404 and "No trial 999999" in missing.json()["detail"]
    planned = factories.make_trial(db, study, status=TrialStatus.planned)
    not_started = upload(client, planned.id, bag, experimenter_headers)
    assert not_started.status_code == 409
    assert "has not been started" in not_started.json()["detail"]

    cases = {
        "not a bag": (b"hello, this is text", "neither a zip nor an MCAP file"),
        "a path out of the zip": (_zip({"../../etc/evil.mcap": b"x"}), "point outside it"),
        "a zip bomb": (_zip({"run/run.mcap": bytes(8 * 2**20)}), "refused as a zip bomb"),
        "no bag inside": (_zip({"notes.txt": b"hi"}), "The zip holds no rosbag2"),
        "two bags": (
            _zip({"a/metadata.yaml": b"x", "b/metadata.yaml": b"y"}),
            "The zip holds 2 bags (a/, b/)",
        ),
        "a damaged zip": (bag[: len(bag) // 2], "not a readable zip"),
        "a db3 alone": (b"SQLite format 3\x00" + bytes(100), "without the bag's metadata.yaml"),
        "rosbag2 file compression": (
            _zip({"run/metadata.yaml": COMPRESSED_METADATA, "run/run_0.mcap.zstd": b"x"}),
            "recorded with rosbag2 compression (file mode, zstd)",
        ),
    }
    for case, (data, expected) in cases.items():
        response = upload(client, trial.id, data, experimenter_headers)
        assert response.status_code == 422, (case, response.text)
        assert expected in response.json()["detail"], (case, response.json())
    empty = client.post(
        f"/api/trials/{trial.id}/rosbag", files={"note": (None, "x")}, headers=experimenter_headers
    )
    assert empty.status_code == 422 and "-F bag=@run.zip" in empty.json()["detail"]

    # The protocol names a namespace the robot did not record under: the topics it has are listed.
    study.protocol = {**study.protocol, "ros": {"namespace": "/robot_1"}}
    db.add(study)
    db.commit()
    wrong_topic = upload(client, trial.id, bag, experimenter_headers)
    assert wrong_topic.status_code == 422
    detail = wrong_topic.json()["detail"]
    assert "no odometry topic /robot_1/odom" in detail
    assert "/odom (nav_msgs/msg/Odometry)" in detail and "/tf (tf2_msgs/msg/TFMessage)" in detail
    assert db.exec(select(RobotSummary)).all() == []  # nothing refused was stored


@sqlite_only
def test_an_upload_over_the_limit_is_refused_with_413(settings: Any, db: Session) -> None:
    _study, trial = robot_trial(db)
    user = factories.make_user(db)
    headers = factories.bearer(factories.make_token(db, user))
    run = recorded_run()
    assert len(run.zip_bytes) < 100_000 < len(run.mcap_bytes)
    limits = {"max_body_bytes": 20_000, "max_rosbag_bytes": 100_000}
    small = create_app(settings.model_copy(update=limits))
    with TestClient(small, base_url="http://127.0.0.1") as client:
        response = upload(client, trial.id, run.mcap_bytes, headers, name="run.mcap")
        assert response.status_code == 413
        assert "the limit is 100000 bytes" in response.json()["detail"]
        # The zip is over HCBENCH_MAX_BODY_BYTES but within the bag allowance: it goes through.
        assert len(run.zip_bytes) > limits["max_body_bytes"]
        assert upload(client, trial.id, run.zip_bytes, headers).status_code == 201
