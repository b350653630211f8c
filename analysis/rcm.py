"""Robot-centered metrics (RCM) for human-centered benchmarking of robot navigation.

Three layers, each usable on its own:

1. :func:`summarize_trajectory` turns a timestamped robot trajectory and tracked people into the
   summary a robot reports after a trial (time near each person, speed samples near people, path
   length, ...), plus extras that social-navigation benchmarks also report.
2. One function per metric (:func:`robot_extra_time_ratio`, ..., :func:`deceleration_ratio`)
   returns a :class:`MetricValue`: a number, or a reason why the number does not exist.
3. :func:`trial_metrics` and :func:`condition_metrics` apply the metrics to tidy DataFrames, one
   row per trial and one row per condition.

The formulas, the integration rule and every edge case are documented in ``docs/metrics.md``.
This module is pure: it imports numpy and pandas only.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike

from analysis._checks import require_columns, require_unique, require_values

__all__ = [
    "DEFAULT_STOP_SPEED_MPS",
    "METRICS",
    "METRIC_DESCRIPTIONS",
    "METRIC_LABELS",
    "METRIC_UNITS",
    "NEVER_WITHIN_SOCIAL_REASON",
    "NO_NEAR_SPEED_SAMPLES_REASON",
    "NO_PEOPLE_TRACKED_REASON",
    "NO_ROBOT_REASON",
    "NO_VALID_BASELINE_REASON",
    "PAPER_D_SAFE_M",
    "PAPER_D_SOCIAL_M",
    "PAPER_V_MAX_MPS",
    "MetricValue",
    "PersonExposure",
    "TRIAL_COLUMNS",
    "TrajectorySummary",
    "condition_metrics",
    "deceleration_ratio",
    "extra_distance_ratio",
    "hazard_ratio",
    "human_extra_time_ratio",
    "metric_codebook",
    "robot_baselines",
    "robot_extra_time_ratio",
    "success_ratio",
    "summarize_trajectory",
    "trial_metrics",
]

# Parameters used in the reference study; callers pass their own, these document the defaults.
PAPER_D_SAFE_M = 0.2
PAPER_D_SOCIAL_M = 0.4
PAPER_V_MAX_MPS = 0.3

# Below this forward-difference speed the robot counts as not moving. 1 cm/s is well under the
# commanded speeds of the study (0.3 m/s) yet above typical odometry jitter of a standing robot.
DEFAULT_STOP_SPEED_MPS = 0.01

METRICS: tuple[str, ...] = ("R_extra_r", "R_extra_h", "R_dist", "R_succ", "R_haza", "R_dec")

METRIC_LABELS: dict[str, str] = {
    "R_extra_r": "Robot extra time ratio (R_extra^r)",
    "R_extra_h": "Human extra time ratio (R_extra^h)",
    "R_dist": "Extra distance ratio (R_dist)",
    "R_succ": "Success ratio (R_succ)",
    "R_haza": "Hazard ratio (R_haza)",
    "R_dec": "Deceleration ratio (R_dec)",
}

METRIC_UNITS: dict[str, str] = dict.fromkeys(METRICS, "ratio (dimensionless)")

METRIC_DESCRIPTIONS: dict[str, str] = {
    "R_extra_r": (
        "T^r / T^r_h: mean robot-alone task time for this condition and scenario divided by the "
        "robot's task time in this trial with the participant present."
    ),
    "R_extra_h": (
        "T^h / T^h_r: the participant's task time alone (baseline for this scenario) divided by "
        "the participant's task time in this trial."
    ),
    "R_dist": (
        "D^r / D^r_h: mean robot-alone path length for this condition and scenario divided by "
        "the robot's path length in this trial."
    ),
    "R_succ": ("N_succ / N: share of trials without a collision; 1 or 0 for a single trial."),
    "R_haza": (
        "Mean over people of T_hazard / T_social: time closer than D_safe as a share of time "
        "closer than D_social; people never within D_social are left out of the mean."
    ),
    "R_dec": ("Mean over speed samples taken while within D_social of a person of V_i / V_max."),
}

# Reasons callers may want to match on; every reason is listed in docs/metrics.md.
NO_ROBOT_REASON = "no robot in this condition"
NEVER_WITHIN_SOCIAL_REASON = "robot never came within D_social of a person"
NO_PEOPLE_TRACKED_REASON = "no people were tracked in this trial"
NO_NEAR_SPEED_SAMPLES_REASON = "no speed samples within D_social"
NO_VALID_BASELINE_REASON = "no valid robot-alone baseline run for this condition and scenario"

# Absolute slack (seconds) when checking T_hazard <= T_social, so that a summary computed by a
# robot with a different summation order is not rejected over a rounding difference.
_HAZARD_TOLERANCE_S = 1e-9

_CONDITION_KINDS = ("robot", "human")

# The quantities of the three ratio metrics (numerator, denominator), as their reasons name them.
_RATIO_QUANTITIES: dict[str, tuple[str, str]] = {
    "R_extra_r": ("robot-alone time T^r", "robot time with the human T^r_h"),
    "R_extra_h": ("human-alone time T^h", "human time with the robot T^h_r"),
    "R_dist": ("robot-alone distance D^r", "robot distance with the human D^r_h"),
}

TRIAL_COLUMNS: tuple[str, ...] = (
    "trial_id",
    "condition",
    "scenario",
    "condition_kind",
    "human_time_s",
    "human_baseline_time_s",
    "robot_duration_s",
    "robot_path_length_m",
    "collisions",
    "v_max_mps",
    "people",
    "near_speed_samples_mps",
)
"""The columns :func:`trial_metrics` needs in its ``trials`` frame."""

_BASELINE_COLUMNS = ("condition", "scenario", "duration_s", "path_length_m", "valid")


# --------------------------------------------------------------------------------------------
# Result types
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MetricValue:
    """A metric's value, or the reason it has none; exactly one of the two is ``None``.

    Attributes
    ----------
    value : float or None
        The finite value of the metric.
    reason : str or None
        Why the metric could not be computed, in words an analyst can act on.

    Examples
    --------
    >>> MetricValue.of(0.5)
    MetricValue(value=0.5, reason=None)
    >>> MetricValue.missing("no speed samples within D_social").is_missing
    True
    """

    value: float | None
    reason: str | None

    def __post_init__(self) -> None:
        if (self.value is None) == (self.reason is None):
            raise ValueError("MetricValue needs exactly one of value and reason, not both or none")
        if self.value is not None and not math.isfinite(self.value):
            raise ValueError(f"MetricValue.value must be finite, got {self.value!r}")

    @classmethod
    def of(cls, value: float) -> MetricValue:
        """Wrap a computed value."""
        return cls(value=float(value), reason=None)

    @classmethod
    def missing(cls, reason: str) -> MetricValue:
        """Record that the metric does not exist, and why."""
        return cls(value=None, reason=reason)

    @property
    def is_missing(self) -> bool:
        """True when the metric has no value."""
        return self.value is None


@dataclass(frozen=True)
class PersonExposure:
    """How long, and how close, the robot was to one tracked person.

    Attributes
    ----------
    track_id : str
        The person's tracker id.
    social_time_s : float
        T_social, seconds the robot spent closer than D_social to this person.
    hazard_time_s : float
        T_hazard, seconds the robot spent closer than D_safe; never more than ``social_time_s``.
    min_distance_m : float or None
        Smallest robot-person distance at the robot's timestamps, ``None`` when the person was
        never observed while the robot was recording.
    """

    track_id: str
    social_time_s: float
    hazard_time_s: float
    min_distance_m: float | None

    def __post_init__(self) -> None:
        _check_exposure_times(self.track_id, self.social_time_s, self.hazard_time_s)

    def to_dict(self) -> dict[str, Any]:
        """The person as a plain dict with the robot summary's keys."""
        return {
            "track_id": self.track_id,
            "social_time_s": self.social_time_s,
            "hazard_time_s": self.hazard_time_s,
            "min_distance_m": self.min_distance_m,
        }


@dataclass(frozen=True)
class TrajectorySummary:
    """What a robot reports about one trial, computed from its trajectory.

    Attributes
    ----------
    duration_s : float
        T, last robot timestamp minus first.
    path_length_m : float
        D, sum of straight-line distances between consecutive robot positions.
    people : tuple of PersonExposure
        One entry per tracked person, in the order of the ``people`` mapping.
    near_speed_samples_mps : tuple of float
        Forward-difference robot speed of every interval that starts within D_social of at
        least one present person (one sample per interval, however many people are near).
    min_distance_m : float or None
        Smallest distance to any person, ``None`` when nobody was observed.
    path_irregularity_rad_per_m : float or None
        Total absolute heading change divided by path length, ``None`` when the robot did not
        travel (path length 0).
    time_not_moving_s : float
        Seconds in intervals whose speed was below the stop threshold.
    mean_abs_acceleration_mps2 : float or None
        Time-weighted mean absolute rate of change of speed; ``None`` with fewer than three
        robot samples.
    peak_abs_acceleration_mps2 : float or None
        Largest absolute rate of change of speed; ``None`` with fewer than three samples.
    """

    duration_s: float
    path_length_m: float
    people: tuple[PersonExposure, ...]
    near_speed_samples_mps: tuple[float, ...]
    min_distance_m: float | None
    path_irregularity_rad_per_m: float | None
    time_not_moving_s: float
    mean_abs_acceleration_mps2: float | None
    peak_abs_acceleration_mps2: float | None

    def to_dict(self) -> dict[str, Any]:
        """The summary as plain JSON-ready types, keyed like the robot's trial summary.

        ``collisions`` and ``v_max_mps`` are not part of it: a trajectory cannot tell them.
        """
        return {
            "duration_s": self.duration_s,
            "path_length_m": self.path_length_m,
            "people": [person.to_dict() for person in self.people],
            "near_speed_samples_mps": list(self.near_speed_samples_mps),
            "min_distance_m": self.min_distance_m,
            "path_irregularity_rad_per_m": self.path_irregularity_rad_per_m,
            "time_not_moving_s": self.time_not_moving_s,
            "mean_abs_acceleration_mps2": self.mean_abs_acceleration_mps2,
            "peak_abs_acceleration_mps2": self.peak_abs_acceleration_mps2,
        }


# --------------------------------------------------------------------------------------------
# Trajectory -> summary
# --------------------------------------------------------------------------------------------


def summarize_trajectory(
    robot: ArrayLike,
    people: Mapping[str, ArrayLike],
    *,
    d_safe: float,
    d_social: float,
    stop_speed_mps: float = DEFAULT_STOP_SPEED_MPS,
) -> TrajectorySummary:
    r"""Summarize a robot trajectory and the people around it into per-trial quantities.

    Parameters
    ----------
    robot : array_like, shape (n, 4)
        Rows ``[t, x, y, theta]``: time in seconds (strictly increasing), position in metres,
        heading in radians. At least two rows.
    people : mapping of str to array_like, shape (m, 3)
        For each track id, rows ``[t, x, y]`` on the same clock and frame as the robot. At least
        one row per person; timestamps strictly increasing.
    d_safe : float
        D_safe in metres (the study used 0.2).
    d_social : float
        D_social in metres (the study used 0.4); must be at least ``d_safe``.
    stop_speed_mps : float, optional
        Speed below which an interval counts as not moving (default 0.01 m/s).

    Returns
    -------
    TrajectorySummary
        See the class for every field.

    Raises
    ------
    ValueError
        On a wrong shape, a non-finite number, timestamps that do not strictly increase, or
        thresholds that are not positive or have ``d_safe > d_social``.

    Notes
    -----
    Everything is computed on the robot's clock ``t_0 < t_1 < ... < t_{n-1}``; interval ``i``
    is ``[t_i, t_{i+1})`` with length ``dt_i``.

    * **Speed.** Forward difference per interval, :math:`v_i = \lVert p_{i+1} - p_i\rVert /
      dt_i`, the mean speed over the interval.
    * **People.** Each person's position is linearly interpolated to the robot's timestamps.
      A person is present at ``t_i`` only if ``t_i`` lies within that person's first and last
      observation; there is no extrapolation.
    * **Time within a distance (left-endpoint rule).** Interval ``i`` adds its full ``dt_i`` to
      :math:`T_{social}` of a person when the person is present at ``t_i`` and the distance
      :math:`d_i` there is strictly less than D_social (likewise D_safe for
      :math:`T_{hazard}`). So :math:`T_{social} = \sum_i dt_i\,[d_i < D_{social}]`; time is
      dt-weighted, not counted in frames. The last sample opens no interval.
    * **Near speed samples.** :math:`v_i` for every interval whose start is within D_social of
      at least one present person.
    * **Minimum distance.** Smallest :math:`d_i` over all robot timestamps, the last included.
    * **Path irregularity.** :math:`\sum_i |\mathrm{wrap}(\theta_{i+1}-\theta_i)| / D` in
      rad/m, with differences wrapped to [-pi, pi). Necessary turning (for example the 180
      degree turns at the shuttle's waypoints) is included because goals are not known here.
    * **Acceleration.** Each :math:`v_i` belongs to the interval midpoint :math:`m_i`;
      :math:`a_j = (v_{j+1} - v_j) / (m_{j+1} - m_j)`. The mean is time-weighted,
      :math:`\sum_j |a_j| (m_{j+1}-m_j) / (m_{last} - m_0)`, i.e. total absolute speed change
      per second; the peak is :math:`\max_j |a_j|`.

    Examples
    --------
    >>> robot = [[0, 0.0, 0, 0], [1, 0.3, 0, 0], [2, 0.6, 0, 0]]
    >>> person = {"p1": [[0, 0.6, 0.1], [2, 0.6, 0.1]]}
    >>> summary = summarize_trajectory(robot, person, d_safe=0.2, d_social=0.4)
    >>> summary.path_length_m, summary.people[0].social_time_s, summary.near_speed_samples_mps
    (0.6, 1.0, (0.3,))
    """
    _check_thresholds(d_safe=d_safe, d_social=d_social, stop_speed_mps=stop_speed_mps)
    robot_track = _validated_track(robot, what="robot", column_names=("t", "x", "y", "theta"))
    if robot_track.shape[0] < 2:
        raise ValueError(
            "robot trajectory needs at least two samples to measure time and distance; "
            f"got {robot_track.shape[0]}"
        )
    if not isinstance(people, Mapping):
        raise ValueError(
            f"people must be a mapping of track id to [[t, x, y], ...]; got {type(people).__name__}"
        )

    times = robot_track[:, 0]
    positions = robot_track[:, 1:3]
    headings = robot_track[:, 3]
    interval_s = np.diff(times)
    step_m = np.linalg.norm(np.diff(positions, axis=0), axis=1)
    speed_mps = step_m / interval_s
    path_length_m = float(np.sum(step_m))

    exposures: list[PersonExposure] = []
    near_anyone = np.zeros(interval_s.shape, dtype=bool)
    for track_id, track in people.items():
        person_track = _validated_track(
            track, what=f"person {track_id!r}", column_names=("t", "x", "y")
        )
        distance_m = _distance_on_robot_clock(times, positions, person_track)
        # NaN (person absent) compares False, so absent intervals never count.
        at_interval_start = distance_m[:-1]
        within_social = at_interval_start < d_social
        within_safe = at_interval_start < d_safe
        near_anyone |= within_social
        observed = ~np.isnan(distance_m)
        exposures.append(
            PersonExposure(
                track_id=str(track_id),
                # Same-length masked sums keep hazard <= social exactly, not just up to rounding.
                social_time_s=float(np.sum(np.where(within_social, interval_s, 0.0))),
                hazard_time_s=float(np.sum(np.where(within_safe, interval_s, 0.0))),
                min_distance_m=float(np.min(distance_m[observed])) if observed.any() else None,
            )
        )

    observed_minima = [p.min_distance_m for p in exposures if p.min_distance_m is not None]
    return TrajectorySummary(
        duration_s=float(times[-1] - times[0]),
        path_length_m=path_length_m,
        people=tuple(exposures),
        near_speed_samples_mps=tuple(float(v) for v in speed_mps[near_anyone]),
        min_distance_m=min(observed_minima) if observed_minima else None,
        path_irregularity_rad_per_m=_path_irregularity(headings, path_length_m),
        time_not_moving_s=float(np.sum(interval_s[speed_mps < stop_speed_mps])),
        **_acceleration_stats(times, speed_mps),
    )


def _distance_on_robot_clock(
    robot_times: np.ndarray, robot_positions: np.ndarray, person_track: np.ndarray
) -> np.ndarray:
    """Robot-person distance at each robot timestamp; NaN where the person was not observed."""
    person_times = person_track[:, 0]
    person_x = np.interp(robot_times, person_times, person_track[:, 1])
    person_y = np.interp(robot_times, person_times, person_track[:, 2])
    distance = np.hypot(robot_positions[:, 0] - person_x, robot_positions[:, 1] - person_y)
    # np.interp clamps outside the observed span; a person we did not see is absent, not frozen.
    observed = (robot_times >= person_times[0]) & (robot_times <= person_times[-1])
    return np.where(observed, distance, np.nan)


def _path_irregularity(headings: np.ndarray, path_length_m: float) -> float | None:
    """Total absolute heading change per metre; None when the robot did not travel."""
    if path_length_m <= 0.0:
        return None
    # Wrap to [-pi, pi) so a heading going from +179 to -179 degrees is a 2 degree turn.
    turn = (np.diff(headings) + np.pi) % (2.0 * np.pi) - np.pi
    return float(np.sum(np.abs(turn)) / path_length_m)


def _acceleration_stats(times: np.ndarray, speed_mps: np.ndarray) -> dict[str, float | None]:
    """Mean (time-weighted) and peak absolute rate of change of speed."""
    if speed_mps.size < 2:
        return {"mean_abs_acceleration_mps2": None, "peak_abs_acceleration_mps2": None}
    midpoints = (times[:-1] + times[1:]) / 2.0
    gap_s = np.diff(midpoints)
    abs_acceleration = np.abs(np.diff(speed_mps)) / gap_s
    return {
        # Weighting by the gap makes uneven sampling count by time, not by sample.
        "mean_abs_acceleration_mps2": float(
            np.sum(abs_acceleration * gap_s) / (midpoints[-1] - midpoints[0])
        ),
        "peak_abs_acceleration_mps2": float(np.max(abs_acceleration)),
    }


def _validated_track(data: ArrayLike, *, what: str, column_names: tuple[str, ...]) -> np.ndarray:
    """A float array of shape (n, len(column_names)), finite, with increasing first column."""
    row_form = "[" + ", ".join(column_names) + "]"
    try:
        track = np.asarray(data, dtype=float)
    except (TypeError, ValueError) as error:
        raise ValueError(
            f"{what} must be a list of {row_form} rows of numbers, all rows the same length"
        ) from error
    if track.size == 0:
        raise ValueError(f"{what} has no samples; expected rows {row_form}")
    if track.ndim != 2 or track.shape[1] != len(column_names):
        raise ValueError(
            f"{what} must have shape (n, {len(column_names)}) with rows {row_form}; "
            f"got shape {track.shape}"
        )
    finite_rows = np.isfinite(track).all(axis=1)
    if not finite_rows.all():
        row = int(np.argmin(finite_rows))
        raise ValueError(f"{what} row {row} contains NaN or infinity: {track[row].tolist()}")
    steps = np.diff(track[:, 0])
    if np.any(steps <= 0):
        row = int(np.argmax(steps <= 0)) + 1
        raise ValueError(
            f"{what} timestamps must be strictly increasing: row {row} has t={track[row, 0]} "
            f"after t={track[row - 1, 0]} in row {row - 1}; sort the rows and drop duplicates"
        )
    return track


def _check_thresholds(*, d_safe: float, d_social: float, stop_speed_mps: float) -> None:
    for name, value in (("d_safe", d_safe), ("d_social", d_social)):
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a positive distance in metres, got {value!r}")
    if d_safe > d_social:
        raise ValueError(
            f"d_safe ({d_safe} m) must not exceed d_social ({d_social} m): "
            "the hazard zone lies inside the social zone"
        )
    if not (math.isfinite(stop_speed_mps) and stop_speed_mps >= 0):
        raise ValueError(f"stop_speed_mps must be a non-negative speed, got {stop_speed_mps!r}")


# --------------------------------------------------------------------------------------------
# The six metrics
# --------------------------------------------------------------------------------------------


def robot_extra_time_ratio(
    robot_alone_time_s: float | None, robot_with_human_time_s: float | None
) -> MetricValue:
    """Robot extra time ratio, :math:`R^r_{extra} = T^r / T^r_h`.

    Parameters
    ----------
    robot_alone_time_s : float or None
        :math:`T^r`, the robot's task time with nobody around (baseline), in seconds.
    robot_with_human_time_s : float or None
        :math:`T^r_h`, the robot's task time in the trial with the participant, in seconds.

    Returns
    -------
    MetricValue
        The ratio (1 means no slowdown, below 1 means the robot took longer with the human), or
        missing when either time is absent (None or NaN) or not positive.

    Examples
    --------
    >>> robot_extra_time_ratio(60.0, 80.0).value
    0.75
    >>> robot_extra_time_ratio(None, 80.0).reason
    'robot-alone time T^r is missing'
    """
    return _ratio_to_baseline(
        robot_alone_time_s,
        robot_with_human_time_s,
        *_RATIO_QUANTITIES["R_extra_r"],
    )


def human_extra_time_ratio(
    human_alone_time_s: float | None, human_with_robot_time_s: float | None
) -> MetricValue:
    """Human extra time ratio, :math:`R^h_{extra} = T^h / T^h_r`.

    Parameters
    ----------
    human_alone_time_s : float or None
        :math:`T^h`, the participant's task time alone (baseline), in seconds.
    human_with_robot_time_s : float or None
        :math:`T^h_r`, the participant's task time in the trial, in seconds.

    Returns
    -------
    MetricValue
        The ratio, or missing when either time is absent (None or NaN) or not positive.

    Examples
    --------
    >>> human_extra_time_ratio(45.0, 50.0).value
    0.9
    """
    return _ratio_to_baseline(
        human_alone_time_s,
        human_with_robot_time_s,
        *_RATIO_QUANTITIES["R_extra_h"],
    )


def extra_distance_ratio(
    robot_alone_distance_m: float | None, robot_with_human_distance_m: float | None
) -> MetricValue:
    """Extra distance ratio, :math:`R_{dist} = D^r / D^r_h`.

    Parameters
    ----------
    robot_alone_distance_m : float or None
        :math:`D^r`, the robot's path length with nobody around (baseline), in metres.
    robot_with_human_distance_m : float or None
        :math:`D^r_h`, the robot's path length in the trial with the participant, in metres.

    Returns
    -------
    MetricValue
        The ratio (below 1 means a detour), or missing when either distance is absent (None
        or NaN) or not positive.

    Examples
    --------
    >>> extra_distance_ratio(12.0, 12.5).value
    0.96
    """
    return _ratio_to_baseline(
        robot_alone_distance_m,
        robot_with_human_distance_m,
        *_RATIO_QUANTITIES["R_dist"],
    )


def success_ratio(collision_counts: Iterable[int | float | None]) -> MetricValue:
    """Success ratio, :math:`R_{succ} = N_{succ} / N`; a trial succeeds with zero collisions.

    Parameters
    ----------
    collision_counts : iterable of int
        Collisions per trial. ``None`` or NaN means "not recorded": that trial is left out of
        both :math:`N_{succ}` and :math:`N`. Integral floats (``2.0``) are accepted because
        pandas stores integer columns with gaps as floats.

    Returns
    -------
    MetricValue
        The share of successful trials; for one trial 1.0 or 0.0. Missing when no trial has a
        recorded count.

    Raises
    ------
    ValueError
        On a negative or fractional count.

    Examples
    --------
    >>> success_ratio([0, 0, 2, 0]).value
    0.75
    >>> success_ratio([3]).value
    0.0
    """
    recorded: list[int] = []
    for count in collision_counts:
        if _is_absent(count):
            continue
        as_float = float(count)  # type: ignore[arg-type]
        if as_float < 0 or not as_float.is_integer():
            raise ValueError(f"collision counts must be whole numbers >= 0, got {count!r}")
        recorded.append(int(as_float))
    if not recorded:
        return MetricValue.missing("no trial has a recorded collision count")
    n_successful = sum(1 for count in recorded if count == 0)
    return MetricValue.of(n_successful / len(recorded))


def hazard_ratio(people: Iterable[PersonExposure | Mapping[str, Any]] | None) -> MetricValue:
    r"""Hazard ratio, :math:`R_{haza} = \frac{1}{n}\sum_i T^{hazard}_i / T^{social}_i`.

    Parameters
    ----------
    people : iterable of PersonExposure or mapping
        One entry per tracked person with ``social_time_s`` and ``hazard_time_s`` (attributes
        or keys). ``None`` means the exposure was not recorded.

    Returns
    -------
    MetricValue
        Mean over the people with :math:`T^{social}_i > 0` (``n`` counts only them: a person
        the robot never approached says nothing about how close it got). Missing when the
        exposure was not recorded, nobody was tracked, or nobody was ever within D_social.

    Raises
    ------
    ValueError
        When a time is absent, negative or non-finite, or :math:`T^{hazard}_i > T^{social}_i`
        (the hazard zone lies inside the social zone, so this is corrupt input).

    Examples
    --------
    >>> hazard_ratio([
    ...     {"track_id": "a", "social_time_s": 4.0, "hazard_time_s": 1.0},
    ...     {"track_id": "b", "social_time_s": 2.0, "hazard_time_s": 1.0},
    ...     {"track_id": "c", "social_time_s": 0.0, "hazard_time_s": 0.0},
    ... ]).value
    0.375
    """
    if people is None:
        return MetricValue.missing("people exposure not recorded")
    shares: list[float] = []
    n_people = 0
    for person in people:
        n_people += 1
        track_id, social_s, hazard_s = _exposure_times(person)
        _check_exposure_times(track_id, social_s, hazard_s)
        if social_s > 0:
            # The tolerance check above allows hazard a hair above social; cap the share at 1.
            shares.append(min(hazard_s, social_s) / social_s)
    if n_people == 0:
        return MetricValue.missing(NO_PEOPLE_TRACKED_REASON)
    if not shares:
        return MetricValue.missing(NEVER_WITHIN_SOCIAL_REASON)
    return MetricValue.of(sum(shares) / len(shares))


def deceleration_ratio(
    near_speed_samples_mps: Iterable[float] | None, v_max_mps: float | None
) -> MetricValue:
    r"""Deceleration ratio, :math:`R_{dec} = \frac{1}{n}\sum_i V_i / V^{max}`.

    Parameters
    ----------
    near_speed_samples_mps : iterable of float or None
        Robot speeds :math:`V_i` (m/s) measured while within D_social of a person. ``None``
        means not recorded.
    v_max_mps : float or None
        :math:`V^{max}`, the robot's configured maximum speed (m/s).

    Returns
    -------
    MetricValue
        The unweighted mean over samples (as the paper defines it; lower means the robot slowed
        down more near people). Samples above V_max give a share above 1 and are kept, not
        clipped. Missing when there are no samples or V_max is absent or not positive.

    Raises
    ------
    ValueError
        On a negative or non-finite speed sample.

    Examples
    --------
    >>> deceleration_ratio([0.1, 0.2], 0.3).value
    0.5
    """
    if near_speed_samples_mps is None:
        return MetricValue.missing("speed samples not recorded")
    if _is_absent(v_max_mps):
        return MetricValue.missing("V_max is missing")
    v_max = float(v_max_mps)  # type: ignore[arg-type]
    if not math.isfinite(v_max):
        raise ValueError(f"v_max_mps must be finite, got {v_max_mps!r}")
    if v_max <= 0:
        return MetricValue.missing("V_max is not positive")
    samples = np.asarray(list(near_speed_samples_mps), dtype=float)
    if samples.size == 0:
        return MetricValue.missing(NO_NEAR_SPEED_SAMPLES_REASON)
    if not np.all(np.isfinite(samples)) or np.any(samples < 0):
        raise ValueError("near_speed_samples_mps must be finite speeds >= 0 (magnitudes, m/s)")
    return MetricValue.of(float(np.mean(samples / v_max)))


def _ratio_to_baseline(
    numerator: float | None,
    denominator: float | None,
    numerator_name: str,
    denominator_name: str,
) -> MetricValue:
    """Baseline over trial quantity, or missing when either is absent or not positive."""
    for name, quantity in ((numerator_name, numerator), (denominator_name, denominator)):
        if _is_absent(quantity):
            return MetricValue.missing(f"{name} is missing")
        as_float = float(quantity)  # type: ignore[arg-type]
        if not math.isfinite(as_float):
            raise ValueError(f"{name} must be finite, got {quantity!r}")
        if as_float <= 0:
            return MetricValue.missing(f"{name} is not positive")
    return MetricValue.of(float(numerator) / float(denominator))  # type: ignore[arg-type]


def _exposure_times(person: PersonExposure | Mapping[str, Any]) -> tuple[str, float, float]:
    if isinstance(person, Mapping):
        track_id = str(person.get("track_id", "?"))
        fields = (person.get("social_time_s"), person.get("hazard_time_s"))
    else:
        track_id = str(getattr(person, "track_id", "?"))
        fields = (getattr(person, "social_time_s", None), getattr(person, "hazard_time_s", None))
    if any(_is_absent(value) for value in fields):
        raise ValueError(f"person {track_id!r} needs both social_time_s and hazard_time_s")
    return track_id, float(fields[0]), float(fields[1])  # type: ignore[arg-type]


def _check_exposure_times(track_id: str, social_time_s: float, hazard_time_s: float) -> None:
    for name, value in (("social_time_s", social_time_s), ("hazard_time_s", hazard_time_s)):
        if not (math.isfinite(value) and value >= 0):
            raise ValueError(f"person {track_id!r}: {name} must be a finite time >= 0, got {value}")
    if hazard_time_s > social_time_s + _HAZARD_TOLERANCE_S:
        raise ValueError(
            f"person {track_id!r}: hazard_time_s ({hazard_time_s}) exceeds social_time_s "
            f"({social_time_s}); time within D_safe is part of time within D_social, so check "
            "that the two thresholds were not swapped"
        )


def _is_absent(value: object) -> bool:
    """None, NaN or pandas NA: a scalar that was not recorded."""
    if value is None or value is pd.NA or value is pd.NaT:
        return True
    return isinstance(value, float | np.floating) and math.isnan(value)


# --------------------------------------------------------------------------------------------
# Tables
# --------------------------------------------------------------------------------------------


def robot_baselines(baselines: pd.DataFrame) -> pd.DataFrame:
    """Robot-alone baseline time and distance per (condition, scenario).

    Parameters
    ----------
    baselines : pandas.DataFrame
        One row per robot-alone run, columns ``condition``, ``scenario``, ``duration_s``,
        ``path_length_m`` and ``valid`` (bool; invalid runs, e.g. aborted ones, are ignored).

    Returns
    -------
    pandas.DataFrame
        One row per (condition, scenario) present in the input, sorted:

        * ``condition``, ``scenario``
        * ``baseline_time_s`` : mean ``duration_s`` of the valid runs (:math:`T^r`)
        * ``baseline_distance_m`` : mean ``path_length_m`` of the valid runs (:math:`D^r`)
        * ``n_runs`` : number of valid runs; 0 (with NaN baselines) when every run was invalid

    Raises
    ------
    ValueError
        On missing columns, a missing condition, scenario or ``valid`` flag, or a valid run
        without a finite duration and path length.

    Examples
    --------
    >>> runs = pd.DataFrame({
    ...     "condition": ["SNL", "SNL", "SNL"], "scenario": ["passing"] * 3,
    ...     "duration_s": [60.0, 64.0, 10.0], "path_length_m": [12.0, 12.4, 1.0],
    ...     "valid": [True, True, False],
    ... })
    >>> robot_baselines(runs)
      condition scenario  baseline_time_s  baseline_distance_m  n_runs
    0       SNL  passing             62.0                 12.2       2
    """
    require_columns(baselines, _BASELINE_COLUMNS, name="baselines")
    require_values(baselines, ("condition", "scenario", "valid"), name="baselines")
    valid_flags = baselines["valid"]
    if not valid_flags.isin([True, False]).all():
        raise ValueError("baselines.valid must hold True or False for every run")
    valid = baselines[valid_flags.astype(bool)]
    measured = valid[["duration_s", "path_length_m"]].apply(pd.to_numeric, errors="coerce")
    unusable = ~np.isfinite(measured.to_numpy(dtype=float)).all(axis=1)
    if unusable.any():
        first = valid.index[int(np.argmax(unusable))]
        raise ValueError(
            f"baselines row {first!r} is marked valid but lacks a finite duration_s or "
            "path_length_m; fill it in or set valid=False"
        )
    keys = ["condition", "scenario"]
    all_pairs = baselines[keys].drop_duplicates()
    means = (
        valid.assign(duration_s=measured["duration_s"], path_length_m=measured["path_length_m"])
        .groupby(keys, observed=True, sort=False)
        .agg(
            baseline_time_s=("duration_s", "mean"),
            baseline_distance_m=("path_length_m", "mean"),
            n_runs=("duration_s", "size"),
        )
        .reset_index()
    )
    # Pairs whose runs were all invalid stay in the table (n_runs = 0) so the gap is visible.
    table = all_pairs.merge(means, on=keys, how="left")
    table["n_runs"] = table["n_runs"].fillna(0).astype(int)
    return table.sort_values(keys, ignore_index=True)[
        ["condition", "scenario", "baseline_time_s", "baseline_distance_m", "n_runs"]
    ]


def trial_metrics(trials: pd.DataFrame, baselines: pd.DataFrame) -> pd.DataFrame:
    """The six robot-centered metrics for every trial.

    Parameters
    ----------
    trials : pandas.DataFrame
        One row per trial with columns:

        * ``trial_id`` (unique), ``condition``, ``scenario``
        * ``condition_kind`` : ``"robot"``, or ``"human"`` for the human-human (HH) condition
        * ``human_time_s`` : :math:`T^h_r`, the participant's task time in this trial
        * ``human_baseline_time_s`` : :math:`T^h`, the same participant's time alone
        * ``robot_duration_s`` (:math:`T^r_h`), ``robot_path_length_m`` (:math:`D^r_h`)
        * ``collisions`` : count, ``v_max_mps`` : :math:`V^{max}`
        * ``people`` : list of dicts with ``track_id``, ``social_time_s``, ``hazard_time_s``,
          ``min_distance_m``
        * ``near_speed_samples_mps`` : list of robot speeds within D_social

        Cells may be None/NaN where nothing was recorded; HH rows need no robot fields.
    baselines : pandas.DataFrame
        Robot-alone runs, as for :func:`robot_baselines`. A trial's :math:`T^r` and
        :math:`D^r` are the means of the valid runs with the same condition and scenario.

    Returns
    -------
    pandas.DataFrame
        One row per trial, in input order:

        * ``trial_id``, ``condition``, ``scenario``, ``condition_kind``
        * ``R_extra_r``, ``R_extra_h``, ``R_dist``, ``R_succ``, ``R_haza``, ``R_dec`` : float,
          NaN where missing
        * ``R_extra_r_missing`` ... ``R_dec_missing`` : the reason (str) or None
        * ``min_distance_m`` : smallest ``min_distance_m`` over the trial's people, NaN if none

        In HH trials the five robot metrics are missing with reason "no robot in this
        condition"; ``R_extra_h`` is still computed, as a human-partner reference.

    Raises
    ------
    ValueError
        On missing columns, duplicate trial ids, an unknown ``condition_kind``, or invalid
        values reaching a metric (see the metric functions); the message names the first
        such trial in row order.

    Notes
    -----
    The values and reasons are those of the per-trial metric functions, computed column by
    column (the ``people`` and ``near_speed_samples_mps`` lists are exploded once). A row
    whose cells are of another kind (e.g. :class:`PersonExposure` objects, text) or that
    breaks a metric's rule goes through the per-trial functions themselves.

    Examples
    --------
    >>> trials = pd.DataFrame([{
    ...     "trial_id": "t1", "condition": "SNL", "scenario": "passing",
    ...     "condition_kind": "robot", "human_time_s": 50.0, "human_baseline_time_s": 45.0,
    ...     "robot_duration_s": 80.0, "robot_path_length_m": 12.5, "collisions": 0,
    ...     "v_max_mps": 0.3, "near_speed_samples_mps": [0.15],
    ...     "people": [{"track_id": "p", "social_time_s": 4.0, "hazard_time_s": 1.0,
    ...                 "min_distance_m": 0.15}],
    ... }])
    >>> runs = pd.DataFrame({"condition": ["SNL"], "scenario": ["passing"],
    ...                      "duration_s": [60.0], "path_length_m": [12.0], "valid": [True]})
    >>> trial_metrics(trials, runs).loc[0, list(METRICS)].tolist()
    [0.75, 0.9, 0.96, 1.0, 0.25, 0.5]
    """
    require_columns(trials, TRIAL_COLUMNS, name="trials")
    require_values(trials, ("trial_id", "condition", "scenario", "condition_kind"), name="trials")
    require_unique(trials, "trial_id", name="trials")
    unknown_kinds = sorted({str(k) for k in trials["condition_kind"]} - set(_CONDITION_KINDS))
    if unknown_kinds:
        raise ValueError(f"trials.condition_kind must be 'robot' or 'human', found {unknown_kinds}")

    baseline_by_pair = {
        (row.condition, row.scenario): row
        for row in robot_baselines(baselines).itertuples(index=False)
        if row.n_runs > 0
    }
    try:
        values, reasons, min_distance, by_rule = _metrics_by_column(trials, baseline_by_pair)
    except (TypeError, ValueError, OverflowError):
        # Cells of a kind the column-wise rules do not know: every row takes the per-trial path.
        n = len(trials)
        values = {metric: np.full(n, np.nan) for metric in METRICS}
        reasons = {metric: np.full(n, None, dtype=object) for metric in METRICS}
        min_distance, by_rule = np.full(n, np.nan), np.zeros(n, dtype=bool)
    # Rows the column-wise rules cannot vouch for (unusual cells, or a value that would break a
    # metric's rule) go through the per-trial functions, which compute them or raise naming the
    # trial. Only those rows can raise, so the first error is the same as row by row.
    for position in np.flatnonzero(~by_rule):
        trial = trials.iloc[[position]].to_dict("records")[0]
        try:
            row = _one_trial(trial, baseline_by_pair)
        except ValueError as error:
            # Name the trial so the analyst knows which row to fix.
            if str(error).startswith("trial "):
                raise
            raise ValueError(f"trial {trial['trial_id']!r}: {error}") from error
        for metric in METRICS:
            value = row[metric].value
            values[metric][position] = np.nan if value is None else value
            reasons[metric][position] = row[metric].reason
        min_distance[position] = row["min_distance_m"]
    table = pd.DataFrame(
        {
            "trial_id": trials["trial_id"].to_numpy(),
            "condition": trials["condition"].to_numpy(),
            "scenario": trials["scenario"].to_numpy(),
            "condition_kind": trials["condition_kind"].to_numpy(),
        }
    )
    for metric in METRICS:
        table[metric] = values[metric]
    for metric in METRICS:
        # object dtype keeps None as None; pandas would otherwise turn it into NaN.
        table[f"{metric}_missing"] = pd.Series(reasons[metric], dtype=object)
    table["min_distance_m"] = min_distance
    return table


def _metrics_by_column(
    trials: pd.DataFrame, baseline_by_pair: Mapping[tuple, Any]
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], np.ndarray, np.ndarray]:
    """The rules of the six metric functions applied to whole columns at once.

    Returns the metric values (NaN where missing), the reasons (object arrays, None where
    present), the minimum distances and ``by_rule``: the rows whose cells are all of the
    ordinary kinds (numbers or absent, lists of numbers and of person dicts) and break no rule.
    The other rows' entries are placeholders for :func:`_one_trial` to fill in.
    """
    n = len(trials)
    human = (trials["condition_kind"] == "human").to_numpy(dtype=bool)
    robot = ~human
    values = {metric: np.full(n, np.nan) for metric in METRICS}
    reasons = {metric: np.full(n, None, dtype=object) for metric in METRICS}

    human_alone, human_alone_ok = _numbers_or_absent(trials["human_baseline_time_s"])
    human_time, human_time_ok = _numbers_or_absent(trials["human_time_s"])
    by_rule = human_alone_ok & human_time_ok
    values["R_extra_h"], reasons["R_extra_h"] = _ratios(
        human_alone, human_time, _RATIO_QUANTITIES["R_extra_h"]
    )

    # Robot-alone baselines of each robot trial's (condition, scenario); NaN when none.
    baseline_time = np.full(n, np.nan)
    baseline_distance = np.full(n, np.nan)
    pairs = zip(trials["condition"].tolist(), trials["scenario"].tolist(), strict=True)
    for position, (pair, is_robot) in enumerate(zip(pairs, robot.tolist(), strict=True)):
        baseline = baseline_by_pair.get(pair) if is_robot else None
        if baseline is not None:
            baseline_time[position] = baseline.baseline_time_s
            baseline_distance[position] = baseline.baseline_distance_m
    has_baseline = ~np.isnan(baseline_time)
    robot_time, robot_time_ok = _numbers_or_absent(trials["robot_duration_s"])
    robot_distance, robot_distance_ok = _numbers_or_absent(trials["robot_path_length_m"])
    robot_ok = (
        robot_time_ok & robot_distance_ok & ~np.isinf(baseline_time) & ~np.isinf(baseline_distance)
    )
    for metric, baseline, quantity in (
        ("R_extra_r", baseline_time, robot_time),
        ("R_dist", baseline_distance, robot_distance),
    ):
        value, reason = _ratios(baseline, quantity, _RATIO_QUANTITIES[metric])
        values[metric] = np.where(has_baseline, value, np.nan)
        reasons[metric] = np.where(has_baseline, reason, NO_VALID_BASELINE_REASON)

    collisions, collisions_ok = _numbers_or_absent(trials["collisions"])
    recorded = ~np.isnan(collisions)
    with np.errstate(invalid="ignore"):
        whole = (collisions >= 0) & (collisions == np.floor(collisions))
    robot_ok &= collisions_ok & (~recorded | whole)
    values["R_succ"] = np.where(recorded, (collisions == 0).astype(float), np.nan)
    reasons["R_succ"] = np.where(recorded, None, "collision count not recorded")

    people = _exploded_people(trials["people"])
    robot_ok &= people.ok
    values["R_haza"], reasons["R_haza"] = people.hazard_ratios()
    min_distance = people.min_distances()

    v_max, v_max_ok = _numbers_or_absent(trials["v_max_mps"])
    speeds = _exploded_speeds(trials["near_speed_samples_mps"])
    robot_ok &= v_max_ok & speeds.ok
    values["R_dec"], reasons["R_dec"] = speeds.deceleration_ratios(v_max)

    by_rule &= human | robot_ok
    for metric in METRICS:
        if metric != "R_extra_h":
            values[metric] = np.where(human, np.nan, values[metric])
            reasons[metric] = np.where(human, NO_ROBOT_REASON, reasons[metric])
        # A present value must be finite (MetricValue's rule); leave overflows to _one_trial.
        by_rule &= np.isfinite(values[metric]) | (reasons[metric] != None)  # noqa: E711
    min_distance = np.where(human, np.nan, min_distance)
    return values, reasons, min_distance, by_rule


def _numbers_or_absent(column: pd.Series) -> tuple[np.ndarray, np.ndarray]:
    """A column as floats (NaN where absent) and whether each cell is absent or finite.

    Cells that are neither (infinity, text, ...) are left to the per-trial functions.
    """
    dtype = column.dtype
    if pd.api.types.is_float_dtype(dtype) or pd.api.types.is_integer_dtype(dtype):
        numbers = column.to_numpy(dtype=float, na_value=np.nan)
        return numbers, ~np.isinf(numbers)
    numbers = np.full(len(column), np.nan)
    usable = np.ones(len(column), dtype=bool)
    for position, cell in enumerate(column.tolist()):
        if _is_absent(cell):
            continue
        if isinstance(cell, bool | int | float | np.integer | np.floating):
            numbers[position] = float(cell)
            usable[position] = math.isfinite(numbers[position])
        else:
            usable[position] = False
    return numbers, usable


def _ratios(
    numerator: np.ndarray, denominator: np.ndarray, names: tuple[str, str]
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_ratio_to_baseline` on whole columns (no infinities: those rows are excluded)."""
    numerator_name, denominator_name = names
    reason = np.full(numerator.shape, None, dtype=object)
    # Lowest priority first: the numerator is checked before the denominator.
    with np.errstate(invalid="ignore"):
        reason[np.isnan(denominator)] = f"{denominator_name} is missing"
        reason[denominator <= 0] = f"{denominator_name} is not positive"
        reason[np.isnan(numerator)] = f"{numerator_name} is missing"
        reason[numerator <= 0] = f"{numerator_name} is not positive"
    present = reason == None  # noqa: E711
    value = np.full(numerator.shape, np.nan)
    with np.errstate(all="ignore"):
        value[present] = numerator[present] / denominator[present]
    return value, reason


def _list_cell(cell: object) -> tuple[bool, list | None]:
    """(ordinary, the list or None): a cell that is absent, a list, a tuple or a 1-d array."""
    if _is_absent(cell):
        return True, None
    if isinstance(cell, list | tuple) or (isinstance(cell, np.ndarray) and cell.ndim == 1):
        return True, list(cell)
    return False, None


@dataclass
class _ExplodedPeople:
    """Every trial's people, one entry per person, with the trial's position in ``row``."""

    n_trials: int
    recorded: np.ndarray  # the trial's people cell is a list
    n_people: np.ndarray
    row: np.ndarray
    social_s: np.ndarray
    hazard_s: np.ndarray
    min_distance_m: np.ndarray  # NaN where the person has none
    ok: np.ndarray  # the trial's people break no rule of hazard_ratio

    def hazard_ratios(self) -> tuple[np.ndarray, np.ndarray]:
        """:func:`hazard_ratio` per trial."""
        near = self.social_s > 0
        with np.errstate(all="ignore"):
            shares = np.minimum(self.hazard_s, self.social_s) / self.social_s
        # bincount adds each trial's shares in list order, as sum() does.
        total = np.bincount(self.row[near], weights=shares[near], minlength=self.n_trials)
        n_near = np.bincount(self.row[near], minlength=self.n_trials)
        reason = np.full(self.n_trials, None, dtype=object)
        reason[n_near == 0] = NEVER_WITHIN_SOCIAL_REASON
        reason[self.n_people == 0] = NO_PEOPLE_TRACKED_REASON
        reason[~self.recorded] = "people exposure not recorded"
        value = np.full(self.n_trials, np.nan)
        present = reason == None  # noqa: E711
        value[present] = total[present] / n_near[present]
        return value, reason

    def min_distances(self) -> np.ndarray:
        """:func:`_smallest_person_distance` per trial."""
        known = ~np.isnan(self.min_distance_m)
        smallest = np.full(self.n_trials, np.inf)
        np.minimum.at(smallest, self.row[known], self.min_distance_m[known])
        n_known = np.bincount(self.row[known], minlength=self.n_trials)
        return np.where(n_known > 0, smallest, np.nan)


def _exploded_people(column: pd.Series) -> _ExplodedPeople:
    n = len(column)
    recorded = np.zeros(n, dtype=bool)
    n_people = np.zeros(n, dtype=np.int64)
    ok = np.ones(n, dtype=bool)
    rows: list[int] = []
    social: list[float] = []
    hazard: list[float] = []
    distance: list[float] = []
    number = bool | int | float | np.integer | np.floating
    for position, cell in enumerate(column.tolist()):
        ordinary, people = _list_cell(cell)
        if not ordinary:
            ok[position] = False
            continue
        if people is None:
            continue
        recorded[position] = True
        n_people[position] = len(people)
        for person in people:
            if not isinstance(person, dict):
                ok[position] = False
                continue
            social_s = person.get("social_time_s")
            hazard_s = person.get("hazard_time_s")
            min_m = person.get("min_distance_m")
            if not (isinstance(social_s, number) and isinstance(hazard_s, number)):
                ok[position] = False
                continue
            if _is_absent(min_m):
                min_m = np.nan
            elif not isinstance(min_m, number):
                ok[position] = False
                continue
            rows.append(position)
            social.append(float(social_s))
            hazard.append(float(hazard_s))
            distance.append(float(min_m))
    row = np.asarray(rows, dtype=np.int64)
    social_s = np.asarray(social, dtype=float)
    hazard_s = np.asarray(hazard, dtype=float)
    # The rules of _check_exposure_times; a trial breaking one goes to hazard_ratio to raise.
    with np.errstate(invalid="ignore"):
        broken = ~(
            np.isfinite(social_s)
            & np.isfinite(hazard_s)
            & (social_s >= 0)
            & (hazard_s >= 0)
            & (hazard_s <= social_s + _HAZARD_TOLERANCE_S)
        )
    ok[row[broken]] = False
    return _ExplodedPeople(
        n_trials=n,
        recorded=recorded,
        n_people=n_people,
        row=row,
        social_s=social_s,
        hazard_s=hazard_s,
        min_distance_m=np.asarray(distance, dtype=float),
        ok=ok,
    )


@dataclass
class _ExplodedSpeeds:
    """Every trial's near speed samples, concatenated; trial i's are ``samples[start[i]:...]``."""

    recorded: np.ndarray
    length: np.ndarray
    start: np.ndarray
    samples: np.ndarray
    ok: np.ndarray

    def deceleration_ratios(self, v_max: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:func:`deceleration_ratio` per trial (``v_max`` NaN where absent)."""
        reason = np.full(len(v_max), None, dtype=object)
        with np.errstate(invalid="ignore"):
            reason[self.length == 0] = NO_NEAR_SPEED_SAMPLES_REASON
            reason[v_max <= 0] = "V_max is not positive"
        reason[np.isnan(v_max)] = "V_max is missing"
        reason[~self.recorded] = "speed samples not recorded"
        value = np.full(len(v_max), np.nan)
        present = (reason == None) & self.ok  # noqa: E711
        # One 2-d block per sample count: np.mean along rows sums each row as it sums a 1-d
        # array (pairwise), so every value is the one deceleration_ratio gives.
        for length in np.unique(self.length[present]):
            trials = np.flatnonzero(present & (self.length == length))
            block = self.samples[self.start[trials, None] + np.arange(length)]
            value[trials] = np.mean(block / v_max[trials, None], axis=1)
        return value, reason


def _exploded_speeds(column: pd.Series) -> _ExplodedSpeeds:
    n = len(column)
    recorded = np.zeros(n, dtype=bool)
    length = np.zeros(n, dtype=np.int64)
    ok = np.ones(n, dtype=bool)
    lists: list[list] = []
    for position, cell in enumerate(column.tolist()):
        ordinary, speeds = _list_cell(cell)
        if not ordinary:
            ok[position] = False
        elif speeds is not None:
            recorded[position] = True
            length[position] = len(speeds)
            lists.append(speeds)
    flat = [speed for speeds in lists for speed in speeds]
    # The conversion deceleration_ratio makes, on all samples at once.
    samples = np.asarray(flat, dtype=float)
    if samples.shape != (len(flat),):
        raise ValueError("speed samples are not all numbers")
    start = np.zeros(n, dtype=np.int64)
    start[1:] = np.cumsum(length)[:-1]
    bad = ~np.isfinite(samples) | (samples < 0)
    with_bad = np.bincount(np.repeat(np.arange(n), length)[bad], minlength=n) > 0
    return _ExplodedSpeeds(
        recorded=recorded, length=length, start=start, samples=samples, ok=ok & ~with_bad
    )


def _one_trial(trial: dict[str, Any], baseline_by_pair: Mapping[tuple, Any]) -> dict[str, Any]:
    """The six MetricValues and the minimum distance for one trial record."""
    human = human_extra_time_ratio(trial["human_baseline_time_s"], trial["human_time_s"])
    if trial["condition_kind"] == "human":
        no_robot = MetricValue.missing(NO_ROBOT_REASON)
        result: dict[str, Any] = dict.fromkeys(METRICS, no_robot)
        result["R_extra_h"] = human
        result["min_distance_m"] = np.nan
        return result

    baseline = baseline_by_pair.get((trial["condition"], trial["scenario"]))
    if baseline is None:
        extra_time = distance = MetricValue.missing(NO_VALID_BASELINE_REASON)
    else:
        extra_time = robot_extra_time_ratio(baseline.baseline_time_s, trial["robot_duration_s"])
        distance = extra_distance_ratio(baseline.baseline_distance_m, trial["robot_path_length_m"])

    collisions = trial["collisions"]
    if _is_absent(collisions):
        success = MetricValue.missing("collision count not recorded")
    else:
        success = success_ratio([collisions])

    people = _list_or_none(trial["people"], column="people", trial_id=trial["trial_id"])
    speeds = _list_or_none(
        trial["near_speed_samples_mps"], column="near_speed_samples_mps", trial_id=trial["trial_id"]
    )
    return {
        "R_extra_r": extra_time,
        "R_extra_h": human,
        "R_dist": distance,
        "R_succ": success,
        "R_haza": hazard_ratio(people),
        "R_dec": deceleration_ratio(speeds, trial["v_max_mps"]),
        "min_distance_m": _smallest_person_distance(people),
    }


def _list_or_none(cell: object, *, column: str, trial_id: object) -> list | None:
    """A list-valued cell as a list; None when the cell holds None or NaN."""
    if _is_absent(cell):
        return None
    if isinstance(cell, str | bytes | Mapping) or not isinstance(cell, Iterable):
        raise ValueError(f"trial {trial_id!r}: {column} must be a list, got {type(cell).__name__}")
    return list(cell)


def _smallest_person_distance(people: list | None) -> float:
    if not people:
        return np.nan
    distances = []
    for person in people:
        value = (
            person.get("min_distance_m")
            if isinstance(person, Mapping)
            else getattr(person, "min_distance_m", None)
        )
        if not _is_absent(value):
            distances.append(float(value))
    return min(distances) if distances else np.nan


def condition_metrics(
    trial_metrics_df: pd.DataFrame, by: str | Sequence[str] = ("condition",)
) -> pd.DataFrame:
    """Per-condition summary of the trial-level metrics.

    Parameters
    ----------
    trial_metrics_df : pandas.DataFrame
        Output of :func:`trial_metrics` (the ``by`` columns and the six metric columns are
        required; the ``<metric>_missing`` columns are used when present).
    by : str or sequence of str, optional
        Grouping columns, default ``("condition",)``; e.g. ``("condition", "scenario")``.

    Returns
    -------
    pandas.DataFrame
        One row per observed group, sorted by ``by``:

        * the ``by`` columns
        * ``n`` : number of trials in the group
        * for each metric ``M`` in :data:`METRICS`:

          - ``M`` : mean over the group's trials where ``M`` is present. For ``R_succ`` this
            is :math:`N_{succ} / N` with N the trials whose collision count is known.
          - ``M_n`` : number of trials that contributed
          - ``M_missing`` : None when ``M`` has a value, else the distinct trial-level reasons
            joined with "; " (or "no trial has a value" if the reason columns are absent)

    Examples
    --------
    >>> tm = pd.DataFrame({"condition": ["A", "A", "B"], "R_extra_r": [0.8, 0.6, np.nan],
    ...                    "R_extra_h": 0.9, "R_dist": 1.0, "R_succ": [1.0, 0.0, np.nan],
    ...                    "R_haza": 0.5, "R_dec": 0.5})
    >>> condition_metrics(tm)[["condition", "n", "R_extra_r", "R_succ", "R_succ_n"]].values.tolist()
    [['A', 2, 0.7, 0.5, 2], ['B', 1, nan, nan, 0]]
    """
    group_columns = [by] if isinstance(by, str) else list(by)
    if not group_columns:
        raise ValueError("by must name at least one column")
    require_columns(trial_metrics_df, (*group_columns, *METRICS), name="trial_metrics_df")

    rows = []
    for key, group in trial_metrics_df.groupby(group_columns, sort=True, observed=True):
        key_values = key if isinstance(key, tuple) else (key,)
        row: dict[str, Any] = dict(zip(group_columns, key_values, strict=True))
        row["n"] = len(group)
        for metric in METRICS:
            present = group[metric].dropna()
            if metric == "R_succ":
                # Each present R_succ is 1 (no collision) or 0, so the sum is N_succ.
                value = present.sum() / len(present) if len(present) else np.nan
            else:
                value = present.mean() if len(present) else np.nan
            row[metric] = float(value)
            row[f"{metric}_n"] = len(present)
            row[f"{metric}_missing"] = None if len(present) else _group_reason(group, metric)
        rows.append(row)

    columns = [*group_columns, "n"]
    for metric in METRICS:
        columns += [metric, f"{metric}_n", f"{metric}_missing"]
    table = pd.DataFrame(rows, columns=columns)
    for metric in METRICS:
        # Rebuilt as object: the constructor would have read None as NaN in a string column.
        reasons = [row[f"{metric}_missing"] for row in rows]
        table[f"{metric}_missing"] = pd.Series(reasons, index=table.index, dtype=object)
    return table


def _group_reason(group: pd.DataFrame, metric: str) -> str:
    reason_column = f"{metric}_missing"
    if reason_column not in group:
        return "no trial has a value"
    reasons = sorted({str(r) for r in group[reason_column] if not _is_absent(r)})
    return "; ".join(reasons) if reasons else "no trial has a value"


def metric_codebook() -> pd.DataFrame:
    """The metrics as a codebook table.

    Returns
    -------
    pandas.DataFrame
        One row per metric in :data:`METRICS` order with columns ``metric``, ``label``,
        ``unit`` and ``description``.

    Examples
    --------
    >>> metric_codebook().loc[0, "label"]
    'Robot extra time ratio (R_extra^r)'
    """
    return pd.DataFrame(
        {
            "metric": list(METRICS),
            "label": [METRIC_LABELS[m] for m in METRICS],
            "unit": [METRIC_UNITS[m] for m in METRICS],
            "description": [METRIC_DESCRIPTIONS[m] for m in METRICS],
        }
    )
