"""What the agent observes behind the safety layers, and where that makes its decisions settle.

Regulates each of the paper's seven cases with a trained agent three ways and prints, per case, how far
the settled decision is from the analytic optimum ω*:

* behind the default layers, observing the *decision's* feedback (the default: where a layer cut the
  window's authority, the next observation's ω and Δ are what the decision would have done);
* behind the default layers, observing the *applied* ω and Δ (what the layers left);
* without any layer (as the agent was trained).

    python examples/decision_feedback.py results/agent_generalist [--runs 3] [--steps 200]

Without a checkpoint it trains a small generalist first (a minute; its numbers are not the main job's).
"""

from __future__ import annotations

import argparse

import numpy as np

from rl.env import EngagementEnv
from rl.optimum import optimal_engagement
from rl.training import load_policy, regulate
from shared_control import SCENARIOS

SETTINGS = {
    "decision's feedback": {"safety": True, "feedback": "decision"},
    "applied feedback": {"safety": True, "feedback": "applied"},
    "no layers": {"safety": False},
}


def settled_error(policy, case: str, runs: int, steps: int, **env_kwargs) -> float:
    """The largest |settled decision − ω*| over ``runs`` random starts (as ``reproduce`` scores a case)."""
    env = EngagementEnv(scenario=case, **env_kwargs)
    w_star = optimal_engagement(case)
    return max(abs(regulate(policy, env, steps, seed=1000 * r).converged - w_star) for r in range(runs))


def small_generalist():
    """A short training run of the generalist (for trying the example without the main job's checkpoint)."""
    from rl.reproduce import TRAINING_CONFIG, train_generalist

    res, _ = train_generalist(TRAINING_CONFIG, episodes=40, progress=True)
    return res.agent


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoint", nargs="?", help="an agent's .safetensors or an ensemble's folder (the main "
                                                  "job's agent_generalist/; default: train a small one)")
    ap.add_argument("--runs", type=int, default=3, help="random starts per case (default 3)")
    ap.add_argument("--steps", type=int, default=200, help="decisions per run (default 200)")
    args = ap.parse_args()
    agent = load_policy(args.checkpoint) if args.checkpoint else small_generalist()
    policy = agent.numpy_policy()
    print("max |ω − ω*| per case:")
    print(f"{'':22s}" + "".join(f"{c:>8s}" for c in SCENARIOS) + f"{'worst':>8s}")
    for name, kwargs in SETTINGS.items():
        errors = [settled_error(policy, c, args.runs, args.steps, **kwargs) for c in SCENARIOS]
        print(f"{name:22s}" + "".join(f"{e:8.3f}" for e in errors) + f"{max(errors):8.3f}")
    print(f"({len(SCENARIOS)} cases × {args.runs} starts × {args.steps} decisions per setting; "
          f"mean ω* {np.mean([optimal_engagement(c) for c in SCENARIOS]):.3f})")


if __name__ == "__main__":
    main()
