"""How much engagement the safety layers leave on non-stationary trainees, whatever the policy proposes.

Regulates the held-out non-stationary trainees (one of each kind) with two proposals:

* "always the maximum" (constant ζ), the baseline every agent is shown beside;
* the *clairvoyant* proposal, the window's own bound b_k, which no causal policy can know;

behind the default layers (watchdog, predictive filter, budget guard), behind the guard alone, behind the
filter alone, and without layers, and prints the engagement efficiency η = Σω / Σb_k of each, with the
windows over ε.  What no proposal can beat behind a stack bounds what an agent can add to it.

    python examples/engagement_ceiling.py [--windows 200] [--seed 0]
"""

from __future__ import annotations

import argparse

import numpy as np

from rl.baselines import trace_metrics
from rl.env import EngagementEnv
from rl.training import regulate
from shared_control.nonstationary import heldout_trainees

STACKS = {
    "watchdog + filter + guard (the default)": ("watchdog", "filter", "guard"),
    "watchdog + guard": ("watchdog", "guard"),
    "watchdog + filter": ("watchdog", "filter"),
    "no layers": None,
}


class Clairvoyant:
    """Proposes the current window's bound b_k (known only in hindsight: an upper reference, not a policy)."""

    def __init__(self, env: EngagementEnv) -> None:
        self.env = env

    def __call__(self, obs) -> float:
        b, k = self.env.window_bounds, self.env.windows_done
        return float(min(b[min(k, b.size - 1)] / self.env.session.config.max_authority, 1.0))


def run(stack: tuple[str, ...] | None, proposal: str, windows: int, seed: int) -> tuple[list[float], int]:
    effs, violations = [], 0
    for model in heldout_trainees(7, seed):
        env = EngagementEnv(trainee="nonstationary", model=model, safety=stack is not None, layers=stack or (),
                            episode_windows=windows)
        policy = (lambda obs: 1.0) if proposal == "constant ζ" else Clairvoyant(env)
        m = trace_metrics(regulate(policy, env, windows, initial_omega=0.0, seed=seed), env.window_bounds)
        effs.append(m.efficiency)
        violations += m.violations
    return effs, violations


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--windows", type=int, default=200, help="decision windows per trainee (default 200)")
    ap.add_argument("--seed", type=int, default=0, help="which held-out trainees (default 0)")
    args = ap.parse_args()
    kinds = [m.kind for m in heldout_trainees(7, args.seed)]
    print(f"η on the held-out trainees ({', '.join(kinds)}), {args.windows} windows each, from ω = 0\n")
    print("| stack | proposal | mean η | worst η | windows over ε |\n|---|---|---|---|---|")
    for name, stack in STACKS.items():
        for proposal in ("constant ζ", "clairvoyant b_k"):
            effs, viol = run(stack, proposal, args.windows, args.seed)
            print(f"| {name} | {proposal} | {np.mean(effs):.3f} | {np.min(effs):.3f} | {viol} |", flush=True)


if __name__ == "__main__":
    main()
