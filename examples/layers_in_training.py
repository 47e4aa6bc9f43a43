"""What makes a better agent behind the safety layers? The training's ways, one seed, side by side.

The generalist (the main job's agent: the trainee distribution, its reward, the validated snapshot) is
trained from the same seed in each of these ways, two processes at a time:

* ``paper``: as the paper's Algorithm 1 does, on the MDP without the layers (``dualtrain reproduce``'s way);
* ``layers``: behind the default stack it is deployed with (input watchdog, predictive filter, budget guard),
  observing the decision's own consequences where a layer cut it;
* ``forecast``: behind the layers, with the forecast observation (the last three windows' bounds, the last
  window's trend and its cut share, ``--observation forecast``);
* ``costs``: behind the layers, the paper's observation, the reward charging the layers' cuts and the swings;
* ``forecast+costs``: both;
* ``layers+ns`` and ``forecast+ns``: behind the layers (the paper's observation, or the forecast one), half
  of the training trainees non-stationary (the training kinds and seeds; the held-out ones stay out);
* ``forecast+ns+select``: as ``forecast+ns``, the snapshot kept by engagement behind the layers (η less the
  priced cuts, ``SelectionConfig.criterion = "engagement"``) instead of nearest ω* without them.

Each is then scored behind the default stack, on the seven held-out non-stationary trainees (η, the layers'
cuts, the decision variability, windows over ε) and on the paper's seven cases (the largest |ω − ω*| of
three runs each).  About 8 minutes for two ways on 2 cores, 35 for all eight.

    python examples/layers_in_training.py [--ways paper,layers,...] [--episodes 300] [--seed 0]
"""

from __future__ import annotations

import argparse
from dataclasses import asdict
from functools import partial

import numpy as np

from dualtrain.executor import EngineConfig, run_cells
from dualtrain.heldout import score_nonstationary
from rl.ddpg import DDPGConfig
from rl.reproduce import TRAINING_CONFIG, GeneralistRecipe, score_case, train_generalist
from shared_control import SCENARIOS

COSTS = {"cut_cost": 0.1, "swing_cost": 0.1}
"""The costs of the ``costs`` ways: a window the layers cut throughout costs 0.1, as a swing of 0.1 in ω̂ does."""
LAYERS = {"behind_layers": True}
FORECAST = {"behind_layers": True, "observation": "forecast"}
NS = {"nonstationary_fraction": 0.5}
WAYS = {"paper": GeneralistRecipe(), "layers": GeneralistRecipe(**LAYERS), "forecast": GeneralistRecipe(**FORECAST),
        "costs": GeneralistRecipe(**LAYERS, **COSTS), "forecast+costs": GeneralistRecipe(**FORECAST, **COSTS),
        "layers+ns": GeneralistRecipe(**LAYERS, **NS), "forecast+ns": GeneralistRecipe(**FORECAST, **NS),
        "forecast+ns+select": GeneralistRecipe(**FORECAST, **NS, selection="engagement")}


def train_and_score(way: str, episodes: int, seed: int) -> dict:
    cfg = DDPGConfig(**{**asdict(TRAINING_CONFIG), "seed": seed})
    res, selection = train_generalist(cfg, episodes, seed, progress=False, recipe=WAYS[way])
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
    ap.add_argument("--ways", default=",".join(WAYS),
                    help=f"which ways, comma-separated (default all: {', '.join(WAYS)})")
    args = ap.parse_args()
    ways = args.ways.split(",")
    if not set(ways) <= set(WAYS):
        ap.error(f"--ways: each one of {', '.join(WAYS)}, got {args.ways!r}")
    out = run_cells(partial(train_and_score, episodes=args.episodes, seed=args.seed), ways,
                    EngineConfig(workers=2), desc="trainings")
    print("| trained | snapshot kept | held-out η | layers' cuts | decision variability | windows over ε | "
          "worst \\|ω − ω*\\| on the cases | environment time in training |")
    print("|---|---|---|---|---|---|---|---|")
    for r in out:
        print(f"| {r['way']} | episode {r['episode']} | {r['eta']:.3f} | {r['cuts']} | {r['variability']:.3f} | "
              f"{r['over']} | {r['worst_error']:.3f} | {r['train_env_s']:.0f} s |")


if __name__ == "__main__":
    main()
