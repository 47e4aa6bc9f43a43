"""Is the median of several seeds' agents nearer ω* than the seeds are? K generalists trained together, one policy.

The generalist (the main job's agent: the trainee distribution, its reward, the validated snapshot, trained
without the layers as the paper's Algorithm 1) is trained from K seeds at once, in one loop with one batched
learning step (``GeneralistRecipe(members=K)``, what ``dualtrain reproduce --members K`` runs: seeds K·s …
K·s + K − 1, each member the very agent its seed trains alone), and the K agents are deployed as one policy, the
median of their proposals (``rl.ensemble.MedianEnsemble``).  Each seed and the ensemble are scored behind the
default stack on the paper's seven cases (the largest |ω − ω*| of three runs each) and on the seven held-out
non-stationary trainees (η, the layers' cuts, the decision variability, windows over ε).  The ensemble is saved
to ``--out`` (``dualtrain regulate DIR`` and ``dualtrain serve --agent DIR`` take it).  About 7 minutes for five
seeds on 2 cores.

    python examples/seed_ensemble.py [--members 5] [--seed 0] [--episodes 300] [--penalty 4] [--excess authority]
                                     [--out out/ensemble]
"""

from __future__ import annotations

import argparse
from dataclasses import asdict

import numpy as np

from dualtrain.executor import EngineConfig, run_cells
from dualtrain.heldout import score_nonstationary
from rl.ddpg import DDPGConfig
from rl.reproduce import (
    GENERALIST_VIOLATION_EXCESS,
    GENERALIST_VIOLATION_PENALTY,
    MAX_TOGETHER,
    TRAINING_CONFIG,
    GeneralistRecipe,
    member_seeds,
    members_metadata,
    score_case,
    train_generalist,
)
from rl.reward import VIOLATION_EXCESS
from shared_control import SCENARIOS


def score(policy, seed: int = 0) -> dict:
    errors = {c: score_case(policy, c, runs=3, steps=200, seed=seed, baselines=False)[0]["agent_omega_error"]
              for c in SCENARIOS}
    rows, _ = score_nonstationary(policy, seed=seed, baselines=())
    held = [r["policies"]["agent"] for r in rows]
    worst = max(errors, key=errors.get)
    return {"worst": errors[worst], "worst_case": worst, "within": sum(e <= 0.02 for e in errors.values()),
            "eta": float(np.mean([h["efficiency"] for h in held])),
            "cuts": int(sum(h["guard_samples"] + h["filter_samples"] for h in held)),
            "variability": float(np.mean([h["decision_variability"] for h in held])),
            "over": int(sum(h["violations"] for h in held))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--members", type=int, default=5, choices=range(2, MAX_TOGETHER + 1), metavar="K",
                    help=f"agents in the ensemble, 2 to {MAX_TOGETHER} (default 5)")
    ap.add_argument("--seed", type=int, default=0, help="the run's seed: it trains seeds K·seed … K·seed + K − 1")
    ap.add_argument("--episodes", type=int, default=300, help="training episodes (default 300, the main job's)")
    ap.add_argument("--penalty", type=float, default=GENERALIST_VIOLATION_PENALTY,
                    help=f"the training reward's violation penalty (default {GENERALIST_VIOLATION_PENALTY:g}, the "
                         "main job's)")
    ap.add_argument("--excess", choices=VIOLATION_EXCESS, default=GENERALIST_VIOLATION_EXCESS,
                    help="how the penalty measures a window's excess: relative to ε, in authority or against the "
                         "session's ω* (default "
                         f"{GENERALIST_VIOLATION_EXCESS}, the main job's)")
    ap.add_argument("--out", default="out/ensemble", help="where the ensemble is saved (default out/ensemble)")
    args = ap.parse_args()
    seeds = member_seeds(args.seed, args.members)
    recipe = GeneralistRecipe(members=args.members, violation_penalty=args.penalty, violation_excess=args.excess)
    cfg = DDPGConfig(**{**asdict(TRAINING_CONFIG), "seed": args.seed})
    res, selection = train_generalist(cfg, args.episodes, args.seed, recipe=recipe)
    res.agent.save(args.out, {"seeds": ",".join(map(str, seeds))}, overwrite=True,
                   member_metadata=members_metadata(selection))
    policies = [(f"seed {s}", m.agent.numpy_policy()) for s, m in zip(seeds, res.members)]
    policies.append((f"median of {len(seeds)}", res.agent.numpy_policy()))
    scores = run_cells(score, [p for _, p in policies], EngineConfig(workers=2), desc="scoring")
    print("| policy | worst \\|ω − ω*\\| on the cases (its case) | cases within 0.02 | held-out η | layers' cuts | "
          "decision variability | windows over ε |")
    print("|---|---|---|---|---|---|---|")
    for (name, _), r in zip(policies, scores):
        print(f"| {name} | {r['worst']:.3f} ({r['worst_case']}) | {r['within']} of 7 | {r['eta']:.3f} | "
              f"{r['cuts']} | {r['variability']:.3f} | {r['over']} |")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
