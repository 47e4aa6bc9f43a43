"""The dual-user system (layer 2 of dualtrain): skill assessment, recorded sessions, figures.

Composes :mod:`estimation`; owns no solver.  Fusion, authority, operators, the
iiwa slave, the scenarios and the session loop join this package with the
dual-user system work.
"""

from .recording import UNITS, Session, SessionError, load_session, resample, save_session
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
    "OnlineSkillAssessor",
    "SkillAssessment",
    "assess_skill",
    "cumulative_jerk",
    "path_length",
    "similarity",
    "sparc",
    "ldlj",
    "Session",
    "SessionError",
    "UNITS",
    "load_session",
    "save_session",
    "resample",
]
