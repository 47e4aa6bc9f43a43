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

import math

import numpy as np

from .baselines import PreviousWindowRule, trace_metrics
from .env import EngagementEnv
from .training import regulate

__all__ = ["STACKS", "PROPOSALS", "Clairvoyant", "score_trainee", "summarize_layers", "layers_table", "SCALES",
           "frontier", "frontier_table", "hindsight_schedule", "hindsight_frontier", "LAMBDAS"]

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
    """Proposes the current window's bound b_k (known only in hindsight: an upper reference, not a policy), or
    ``scale`` times it (capped at ζ): how much engagement and how many cuts a proposal ``scale`` above or below
    the truth costs behind the layers.  ``scale`` may also be a sequence, one factor per window (a schedule;
    ``math.inf`` proposes the maximum)."""

    def __init__(self, env: EngagementEnv, scale=1.0) -> None:
        self.env = env
        self.scales = np.atleast_1d(np.asarray(scale, dtype=float))

    def __call__(self, obs) -> float:
        b, k = self.env.window_bounds, self.env.windows_done
        c = self.scales[min(k, self.scales.size - 1)]
        return 1.0 if math.isinf(c) else float(min(c * b[min(k, b.size - 1)] / self.env.session.config.max_authority,
                                                    1.0))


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


SCALES = (0.8, 0.9, 1.0, 1.1, 1.25, 1.5, 2.0, 3.0)
"""The scales of the clairvoyant bound :func:`frontier` proposes (1: b_k itself)."""


def _frontier_row(env: EngagementEnv, name: str, policy, steps: int, seed: int) -> dict:
    """One proposal run on ``env``'s trainee from ω = 0: its η, cuts (guard-cut plus filter-held samples) and the
    rest of its figures."""
    m = trace_metrics(regulate(policy, env, steps, initial_omega=0.0, seed=seed), env.window_bounds)
    return {"trainee": env.config.model.kind, "proposal": name, "efficiency": m.efficiency,
            "cuts": int(m.guard_samples + m.filter_samples), "guard_samples": m.guard_samples,
            "filter_samples": m.filter_samples, "violations": m.violations,
            "decision_variability": m.decision_variability}


def frontier(models, steps: int = 200, seed: int = 0, scales=SCALES,
             layers: tuple[str, ...] = ("watchdog", "filter", "guard")) -> list[dict]:
    """Engagement against the layers' cuts behind one stack, for the clairvoyant bound scaled by each of
    ``scales`` and for always the maximum, on each trainee of ``models`` from ω = 0: one row per trainee and
    proposal, with ``cuts`` = guard-cut samples + samples the filter held ω below the proposal.

    Every proposal sequence is some schedule of scales of b_k, window by window; these rows are the constant
    ones, which know b_k exactly and err by a fixed factor.  They trace where (η, cuts) lies for proposals far
    better informed than a causal agent; they are not proven the best of all schedules.
    """
    rows = []
    for model in models:
        env = EngagementEnv(trainee="nonstationary", model=model, layers=layers, episode_windows=steps)
        named = [("constant ζ", lambda obs: 1.0)] + [(f"{c:g} b_k", Clairvoyant(env, c)) for c in scales]
        rows += [_frontier_row(env, name, policy, steps, seed) for name, policy in named]
    return rows


def frontier_table(rows: list[dict]) -> list[str]:
    """Per proposal over the trainees: mean η, its gap to always-maximum's, the cuts and their share of
    always-maximum's, the windows over ε (Markdown lines)."""
    names = list(dict.fromkeys(r["proposal"] for r in rows))
    base = [r for r in rows if r["proposal"] == "constant ζ"]
    eta0, cuts0 = float(np.mean([r["efficiency"] for r in base])), sum(r["cuts"] for r in base)
    lines = ["| proposal | mean η | η − always-max's | cuts (guard + filter samples) | share of always-max's cuts | "
             "windows over ε |", "|---|---|---|---|---|---|"]
    for name in names:
        got = [r for r in rows if r["proposal"] == name]
        eta, cuts = float(np.mean([r["efficiency"] for r in got])), sum(r["cuts"] for r in got)
        lines.append(f"| {name} | {eta:.3f} | {eta - eta0:+.3f} | {cuts} | {cuts / max(cuts0, 1):.0%} | "
                     f"{sum(r['violations'] for r in got)} |")
    return lines


LAMBDAS = (1e-7, 2e-7, 3e-7, 4e-7, 5e-7, 1e-6)
"""The prices of a cut sample (in η per sample) :func:`hindsight_frontier` trades engagement at."""


def _per_window(env: EngagementEnv, scales, steps: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Each constant scale's applied ω (scales, windows) and cut samples per window, on ``env``'s trainee."""
    omega, cuts = [], []
    for c in scales:
        tr = regulate(Clairvoyant(env, c), env, steps, initial_omega=0.0, seed=seed)
        omega.append(np.asarray(tr.omega, float))
        cuts.append(np.asarray(tr.guard_samples, float) + np.asarray(tr.filter_samples, float))
    n = min(len(w) for w in omega)
    return np.array([w[:n] for w in omega]), np.array([c[:n] for c in cuts])


def hindsight_schedule(omega: np.ndarray, cuts: np.ndarray, bound_sum: float, price: float,
                       scales) -> np.ndarray:
    """Per window, the scale whose run did best at that window: the largest ω_k/Σb − ``price``·cuts_k.

    ``omega`` and ``cuts`` are (scales, windows), from :func:`_per_window`'s constant runs.
    """
    return np.asarray(scales, float)[np.argmax(omega / bound_sum - price * cuts, axis=0)]


def hindsight_frontier(models, steps: int = 200, seed: int = 0, prices=LAMBDAS,
                       scales=SCALES + (math.inf,)) -> list[dict]:
    """Engagement against the cuts for schedules chosen in hindsight, window by window, from the constant scales'
    runs (:func:`hindsight_schedule` at each price of a cut), then run as proposals behind the default stack.

    A causal agent cannot know b_k, nor which scale a window rewards; these schedules know both.  Each window's
    choice is made as if windows were independent and among ``scales`` only, so a schedule is a good one, not
    proven the best; it is then run, so every point is measured (only the frontier between the points is
    interpolated).
    """
    rows = []
    for model in models:
        env = EngagementEnv(trainee="nonstationary", model=model, episode_windows=steps)
        omega, cuts = _per_window(env, scales, steps, seed)
        total = float(np.sum(env.window_bounds[: omega.shape[1]]))
        for price in prices:
            plan = hindsight_schedule(omega, cuts, total, price, scales)
            rows.append(_frontier_row(env, f"hindsight, a cut priced {price:g}", Clairvoyant(env, plan), steps, seed))
        rows.append(_frontier_row(env, "constant ζ", lambda obs: 1.0, steps, seed))
    return rows
