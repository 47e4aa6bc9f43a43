"""The dual-user system (layer 2 of dualtrain).

Skill assessment (Eqs. 2–5), fusion (Eq. 1) and authority (Eq. 6), synthetic
operators, the iiwa slave, recorded sessions, the paper's scenarios and the
one session loop.  Composes :mod:`estimation`; owns no solver.
"""

from .fusion import Authority, AuthorityConfig, fuse, fuse_pose, slerp
from .recording import UNITS, Session, SessionError, load_session, resample, save_session
from .scenarios import SCENARIOS, Scenario, Trajectories, build_session, get_scenario, window_rmse
from .session import (
    ArrayDevice,
    AuthorityPolicy,
    BlockContext,
    ConstantPolicy,
    DecisionContext,
    LearningTraineeDevice,
    OperatorDevice,
    SafetyLayer,
    SessionConfig,
    TrainingSession,
    WindowResult,
)
from .skill import (
    OnlineSkillAssessor,
    SkillAssessment,
    assess_skill,
    cumulative_jerk,
    path_length,
    similarity,
)
from .smoothness import ldlj, sparc

__all__ = [
    "fuse", "fuse_pose", "slerp", "Authority", "AuthorityConfig",
    "OnlineSkillAssessor", "SkillAssessment", "assess_skill", "cumulative_jerk", "path_length", "similarity",
    "sparc", "ldlj",
    "Session", "SessionError", "UNITS", "load_session", "save_session", "resample",
    "SCENARIOS", "Scenario", "Trajectories", "get_scenario", "build_session", "window_rmse",
    "TrainingSession", "SessionConfig", "OperatorDevice", "AuthorityPolicy", "SafetyLayer", "DecisionContext",
    "BlockContext", "WindowResult", "ArrayDevice", "LearningTraineeDevice", "ConstantPolicy",
]
