"""Database tables (SQLModel), one module per aggregate; importing this registers them all."""

from app.models.audit import AuditEvent
from app.models.benchmark import Benchmark, BenchmarkStudy, DependenceModelRow
from app.models.participant import Gender, Participant, ParticipantStatus
from app.models.quality import QualityFlagReview
from app.models.questionnaire import (
    Answer,
    AnswerCorrection,
    QuestionnaireDraft,
    Response,
    ResponseScore,
    TabletDevice,
)
from app.models.robot import Robot, RobotDeadLetter, RobotSummary, SummaryStatus
from app.models.session import (
    BlockStatus,
    MarkerKind,
    SessionBlock,
    SessionStatus,
    StudySession,
    Trial,
    TrialKind,
    TrialMarker,
    TrialStatus,
)
from app.models.study import Condition, ConditionKind, Study
from app.models.user import ApiToken, Role, User

__all__ = [
    "Answer",
    "AnswerCorrection",
    "QuestionnaireDraft",
    "Response",
    "ResponseScore",
    "TabletDevice",
    "ApiToken",
    "BlockStatus",
    "Gender",
    "MarkerKind",
    "SessionBlock",
    "TrialMarker",
    "AuditEvent",
    "Benchmark",
    "BenchmarkStudy",
    "Condition",
    "DependenceModelRow",
    "ConditionKind",
    "Participant",
    "ParticipantStatus",
    "QualityFlagReview",
    "Robot",
    "RobotDeadLetter",
    "RobotSummary",
    "Role",
    "SessionStatus",
    "Study",
    "StudySession",
    "SummaryStatus",
    "Trial",
    "TrialKind",
    "TrialStatus",
    "User",
]
