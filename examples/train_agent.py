"""Algorithm 1 on one case: train the DDPG agent (Table I) on case II-2 and plot its learning curves.

Run:  python examples/train_agent.py [--case II-2] [--episodes 120] [--out DIR]

The agent observes (Φ_Δ, ω, Δ/ε) once per second and sets ω̂; the reward is
Eq. (8), r = ω − Δ (cm), less a penalty on any excess over ε.  The figure shows
the accumulated reward and the mean decision per episode (the paper's Figs. 5,
7, 9, 12, 14) against the analytic optimum ω*.
"""

import argparse
from pathlib import Path

from dualtrain.figures import plot_training
from rl import EngagementEnv, optimal_engagement, train
from rl.reproduce import TRAINING_CONFIG


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--case", default="II-2", help="built-in case")
    parser.add_argument("--episodes", type=int, default=120, help="training episodes of 200 decisions")
    parser.add_argument("--out", default="out/train_agent", help="output folder")
    args = parser.parse_args()

    env = EngagementEnv(scenario=args.case, safety=False)  # the reward's penalty teaches the limit
    out = Path(args.out)
    result = train(env, TRAINING_CONFIG, episodes=args.episodes, log_csv=out / "training.csv")
    star = optimal_engagement(args.case)
    last = result.episodes[-1]
    print(f"last episode: return {last.episode_return:.1f}, mean decision {last.mean_decision:.3f} (ω* = {star:.3f})")
    print(f"time in the environment {result.env_seconds:.1f} s, in learning {result.learn_seconds:.1f} s")
    result.agent.save(out / "agent.safetensors", {"case": args.case}, overwrite=True)
    plot_training(out / "training.png", result.episodes, f"Case {args.case}: Algorithm 1", star)
    print(f"wrote {out / 'agent.safetensors'} and {out / 'training.png'}")


if __name__ == "__main__":
    main()
