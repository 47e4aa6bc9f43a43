"""The agent and its baselines on held-out non-stationary trainees: efficiency against the clairvoyant bound.

The paper's seven cases are stationary, and there an agent within 0.02 of ω* is as good as a constant
authority can be.  Real trainees change from window to window, so every result also scores the agent
on trainees of :mod:`shared_control.nonstationary` drawn from seeds (30 000 and up) and, for the
learning and lagging kinds and the strokes and 3-D reach tasks, from models that no training or
selection draw uses, side by side with the baselines of :mod:`rl.baselines` on the same trainee in
the same run, every one behind the same safety layers.
"""

from __future__ import annotations

import numpy as np

from rl.baselines import BASELINES, compare
from rl.env import EngagementEnv
from shared_control.nonstationary import NonStationaryTrainee, heldout_trainees

__all__ = ["HELDOUT_COUNT", "POLICY_ORDER", "score_nonstationary", "summarize", "markdown_table", "baseline_figures",
           "targets_table"]

HELDOUT_COUNT = 7
"""Held-out non-stationary trainees per result: one of each kind."""

POLICY_ORDER = ("agent",) + BASELINES
"""The columns of the tables: the agent, then the baselines."""


def score_nonstationary(agent, models: list[NonStationaryTrainee] | None = None, steps: int = 200, seed: int = 0,
                        initial_omega: float = 0.0, baselines=BASELINES) -> tuple[list[dict], dict]:
    """Regulate each held-out trainee with ``agent`` and every baseline, behind the default safety layers.

    Returns one row per trainee (its model, mean bound, and each policy's engagement figures) and the
    regulation traces and window bounds of the first trainee, for :func:`dualtrain.figures.plot_against_bound`.
    ``baselines=()`` scores the agent alone.
    """
    models = heldout_trainees(HELDOUT_COUNT, seed) if models is None else list(models)
    rows, first = [], {}
    for i, m in enumerate(models):
        env = EngagementEnv(trainee="nonstationary", model=m, safety=True, episode_windows=steps)
        res = compare(agent, env, steps, seed, initial_omega, baselines)
        rows.append({"kind": m.kind, "task": m.task, "rmse_limit_cm": m.rmse_limit * 100, "reference": m.reference,
                     "seed": m.seed, "bound_mean": float(np.mean(env.window_bounds[:steps])),
                     "policies": {name: met.as_dict() for name, (_, met) in res.items()}})
        if i == 0:
            first = {"model": m, "bounds": env.window_bounds[:steps], "traces": {k: t for k, (t, _) in res.items()}}
    return rows, first


def summarize(rows: list[dict]) -> dict:
    """Per policy over the trainees: mean and worst efficiency, mean authority, violations, decision variability."""
    out = {}
    for name in POLICY_ORDER:
        got = [r["policies"][name] for r in rows if name in r["policies"]]
        if not got:
            continue
        eff = np.array([g["efficiency"] for g in got], dtype=float)
        out[name] = {"efficiency_mean": float(np.nanmean(eff)), "efficiency_min": float(np.nanmin(eff)),
                     "mean_authority": float(np.mean([g["mean_authority"] for g in got])),
                     "violations": int(sum(g["violations"] for g in got)),
                     "decision_variability": float(np.mean([g["decision_variability"] for g in got])),
                     "trainees": len(got)}
    return out


def markdown_table(rows: list[dict], summary: dict) -> list[str]:
    """The per-trainee efficiency table and the summary, as Markdown lines."""
    names = [n for n in POLICY_ORDER if n in summary]
    lines = ["| trainee | task | ε (cm) | reference | mean bound | " + " | ".join(f"{n} η" for n in names) + " |",
             "|---|---|---|---|---|" + "---|" * len(names)]
    for r in rows:
        lines.append(f"| {r['kind']} | {r['task']} | {r['rmse_limit_cm']:.2f} | {r['reference']} | "
                     f"{r['bound_mean']:.3f} | "
                     + " | ".join(f"{r['policies'][n]['efficiency']:.3f}" for n in names) + " |")
    lines += ["", "| policy | mean η | worst η | mean ω | violations | decision variability |",
              "|---|---|---|---|---|---|"]
    for n in names:
        s = summary[n]
        lines.append(f"| {n} | {s['efficiency_mean']:.3f} | {s['efficiency_min']:.3f} | {s['mean_authority']:.3f} | "
                     f"{s['violations']} | {s['decision_variability']:.3f} |")
    return lines


def baseline_figures(steps: int = 200, seed: int = 0) -> dict:
    """Always-maximum's η and cuts and the previous-window rule's η and decision variability on the held-out
    trainees of ``seed`` (what :func:`targets_table` holds each agent to)."""
    rows, _ = score_nonstationary(None, steps=steps, seed=seed, baselines=("constant ζ", "previous window"))
    out = {}
    for name in ("constant ζ", "previous window"):
        got = [r["policies"][name] for r in rows]
        out[name] = {"efficiency": float(np.mean([g["efficiency"] for g in got])),
                     "cuts": int(sum(g["guard_samples"] + g["filter_samples"] for g in got)),
                     "decision_variability": float(np.mean([g["decision_variability"] for g in got]))}
    return out


def targets_table(records: list[dict], baselines: dict) -> list[str]:
    """Each trial's agent against the engagement targets on the held-out trainees, as Markdown lines.

    The targets: η at least always-maximum's − 0.01, the layers' cuts at most half of always-maximum's, decision
    variability at most the previous-window rule's, no window over ε (``records``: sweep records with
    ``heldout_efficiency``, ``heldout_cuts``, ``heldout_variability`` and ``heldout_violations``).
    """
    top, prev = baselines["constant ζ"], baselines["previous window"]
    lines = ["| seed | agent η | η − always-max's | cuts (share of always-max's) | decision variability | "
             "windows over ε | all four met |", "|---|---|---|---|---|---|---|"]
    met = 0
    for r in records:
        eta, cuts, var, over = (r.get(k) for k in ("heldout_efficiency", "heldout_cuts", "heldout_variability",
                                                   "heldout_violations"))
        if eta is None or cuts is None or var is None:
            continue
        ok = (eta >= top["efficiency"] - 0.01, cuts <= 0.5 * top["cuts"], var <= prev["decision_variability"],
              over == 0)
        met += all(ok)
        lines.append(f"| {r['seed']} | {eta:.3f} | {eta - top['efficiency']:+.3f} | {cuts} "
                     f"({cuts / max(top['cuts'], 1):.0%}) | {var:.3f} | {over} | {'yes' if all(ok) else 'no'} |")
    head = [f"Against the targets on the held-out trainees: always-maximum's η {top['efficiency']:.3f} with "
            f"{top['cuts']} cuts, the previous-window rule's variability {prev['decision_variability']:.3f}; "
            f"all four met on {met} of {len(lines) - 2} seeds.", ""]
    return head + lines
