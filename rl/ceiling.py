"""What the safety layers leave: each stack × a few proposals, on the same held-out trainees.

An agent's job is the engagement between what "always the maximum" gets behind the layers and what the
*clairvoyant* proposal gets (each window's own bound b_k, known only in hindsight).  This module measures
both, and a causal rule between them (the previous window's bound), behind each stack: the default one
(input watchdog, predictive filter, budget guard), the guard alone, the filter alone, and no layers.  For
every run it reports η = Σω / Σb_k, the windows over ε, the guard's cut samples, the samples the filter held
ω below the proposal, the windows whose proposal the filter changed at the window's start, and the
within-window variation of ω (Σ|Δω| inside a window, the mean over windows).  What no proposal can beat
behind a stack bounds what an agent can add to it; what the guard alone leaves beside the default stack says
what the filter costs or adds.
"""

from __future__ import annotations

import numpy as np

from .baselines import PreviousWindowRule, trace_metrics
from .env import EngagementEnv
from .training import regulate

__all__ = ["STACKS", "PROPOSALS", "Clairvoyant", "score_trainee", "summarize_layers", "layers_table"]

STACKS: dict[str, tuple[str, ...] | None] = {
    "watchdog + filter + guard (the default)": ("watchdog", "filter", "guard"),
    "watchdog + guard": ("watchdog", "guard"),
    "watchdog + filter": ("watchdog", "filter"),
    "no layers": None,
}
"""The stacks compared, by name: the layers of the environment's default stack each runs (None: none)."""

PROPOSALS = ("constant ζ", "clairvoyant b_k", "previous window")
"""The proposals run behind each stack."""


class Clairvoyant:
    """Proposes the current window's bound b_k (known only in hindsight: an upper reference, not a policy)."""

    def __init__(self, env: EngagementEnv) -> None:
        self.env = env

    def __call__(self, obs) -> float:
        b, k = self.env.window_bounds, self.env.windows_done
        return float(min(b[min(k, b.size - 1)] / self.env.session.config.max_authority, 1.0))


def _policy(name: str, env: EngagementEnv):
    if name == "constant ζ":
        return lambda obs: 1.0
    if name == "clairvoyant b_k":
        return Clairvoyant(env)
    if name == "previous window":
        return PreviousWindowRule(env)
    raise ValueError(f"unknown proposal {name!r}; choose one of {', '.join(PROPOSALS)}")


def score_trainee(model, steps: int = 200, seed: int = 0, stacks: dict | None = None,
                  proposals=PROPOSALS) -> list[dict]:
    """Every stack × proposal on one non-stationary trainee ``model``, from ω = 0: one row each."""
    rows = []
    for stack, layers in (STACKS if stacks is None else stacks).items():
        env = EngagementEnv(trainee="nonstationary", model=model, safety=layers is not None, layers=layers or (),
                            episode_windows=steps)
        for name in proposals:
            m = trace_metrics(regulate(_policy(name, env), env, steps, initial_omega=0.0, seed=seed),
                              env.window_bounds)
            rows.append({"trainee": model.kind, "reference": model.reference, "stack": stack, "proposal": name,
                         **m.as_dict()})
    return rows


def summarize_layers(rows: list[dict]) -> list[dict]:
    """Per stack × proposal over the trainees: mean and worst η, and the sums and means of the other figures."""
    out = []
    keys = list(dict.fromkeys((r["stack"], r["proposal"]) for r in rows))
    for stack, proposal in keys:
        got = [r for r in rows if r["stack"] == stack and r["proposal"] == proposal]
        eff = np.array([r["efficiency"] for r in got], dtype=float)
        out.append({"stack": stack, "proposal": proposal, "efficiency_mean": float(np.nanmean(eff)),
                    "efficiency_min": float(np.nanmin(eff)), "violations": int(sum(r["violations"] for r in got)),
                    "guard_samples": int(sum(r["guard_samples"] for r in got)),
                    "filter_samples": int(sum(r["filter_samples"] for r in got)),
                    "interventions": int(sum(r["interventions"] for r in got)),
                    "omega_variation": float(np.mean([r["omega_variation"] for r in got])),
                    "trainees": len(got)})
    return out


def layers_table(summary: list[dict]) -> list[str]:
    """The summary as Markdown lines."""
    lines = ["| stack | proposal | mean η | worst η | windows over ε | guard-cut samples | filter-held samples | "
             "filter interventions (windows) | Σ\\|Δω\\| per window |", "|---|---|---|---|---|---|---|---|---|"]
    for s in summary:
        lines.append(f"| {s['stack']} | {s['proposal']} | {s['efficiency_mean']:.3f} | {s['efficiency_min']:.3f} | "
                     f"{s['violations']} | {s['guard_samples']} | {s['filter_samples']} | {s['interventions']} | "
                     f"{s['omega_variation']:.3f} |")
    return lines
