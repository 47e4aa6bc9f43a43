"""Does training behind the safety layers give a better agent behind them? One seed, both ways, side by side.

The generalist (the main job's agent: the trainee distribution, its reward, the validated snapshot) is
trained twice from the same seed, in two processes:

* as the paper's Algorithm 1 does, on the MDP without the layers (``dualtrain reproduce``'s way);
* behind the default stack it is deployed with (input watchdog, predictive filter, budget guard), observing
  the decision's own consequences where a layer cut it.

Each is then scored behind the default stack, on the seven held-out non-stationary trainees (η, the layers'
cuts, the decision variability, windows over ε) and on the paper's seven cases (the largest |ω − ω*| of
three runs each).  About 8 minutes on 2 cores.

    python examples/layers_in_training.py [--episodes 300] [--seed 0]
"""

from __future__ import annotations

import argparse
from dataclasses import asdict
from functools import partial

import numpy as np

from dualtrain.executor import EngineConfig, run_cells
from dualtrain.heldout import score_nonstationary
from rl.ddpg import DDPGConfig
from rl.reproduce import TRAINING_CONFIG, score_case, train_generalist
from shared_control import SCENARIOS

WAYS = {"without the layers (the paper's)": {}, "behind the default layers": {"safety": True}}


def train_and_score(way: str, episodes: int, seed: int) -> dict:
    cfg = DDPGConfig(**{**asdict(TRAINING_CONFIG), "seed": seed})
    res, selection = train_generalist(cfg, episodes, seed, progress=False, env_kwargs=WAYS[way])
    rows, _ = score_nonstationary(res.agent, seed=seed, baselines=())
    held = [r["policies"]["agent"] for r in rows]
    errors = [score_case(res.agent, c, runs=3, steps=200, seed=seed, baselines=False)[0]["agent_omega_error"]
              for c in SCENARIOS]
    return {"way": way, "episode": selection["episode"], "eta": float(np.mean([h["efficiency"] for h in held])),
            "cuts": int(sum(h["guard_samples"] + h["filter_samples"] for h in held)),
            "variability": float(np.mean([h["decision_variability"] for h in held])),
            "over": int(sum(h["violations"] for h in held)), "worst_error": max(errors),
            "train_env_s": res.env_seconds}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=300, help="training episodes (default 300, the main job's)")
    ap.add_argument("--seed", type=int, default=0, help="training seed and held-out trainees (default 0)")
    args = ap.parse_args()
    out = run_cells(partial(train_and_score, episodes=args.episodes, seed=args.seed), list(WAYS),
                    EngineConfig(workers=2), desc="trainings")
    print("| trained | snapshot kept | held-out η | layers' cuts | decision variability | windows over ε | "
          "worst \\|ω − ω*\\| on the cases | environment time in training |")
    print("|---|---|---|---|---|---|---|---|")
    for r in out:
        print(f"| {r['way']} | episode {r['episode']} | {r['eta']:.3f} | {r['cuts']} | {r['variability']:.3f} | "
              f"{r['over']} | {r['worst_error']:.3f} | {r['train_env_s']:.0f} s |")


if __name__ == "__main__":
    main()
