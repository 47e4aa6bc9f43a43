"""Algorithm 2: load a trained actor and regulate the trainee's engagement from 10 random starts.

Run:  python examples/regulate.py CHECKPOINT [--case II-2] [--out DIR]

(CHECKPOINT: a .safetensors from examples/train_agent.py or `dualtrain train`, or the folder
`results/agent_generalist` that `dualtrain reproduce` saves, its five generalists' median.)  The agent
runs behind the safety filter and guard; the figure shows the decisions from
each random initial authority converging (the paper's Figs. 15–17) and the
deviation with and without the agent (Fig. 18).
"""

import argparse
from pathlib import Path

import numpy as np

from dualtrain.figures import plot_deviation, plot_regulation
from rl import EngagementEnv, optimal_engagement, regulate
from rl.training import load_policy


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoint", help="trained agent (.safetensors) or an ensemble's folder")
    parser.add_argument("--case", default="II-2", help="built-in case")
    parser.add_argument("--out", default="out/regulate", help="output folder")
    args = parser.parse_args()

    agent = load_policy(args.checkpoint)  # safetensors (and an ensemble's manifest): loading runs no code
    env = EngagementEnv(scenario=args.case)  # safety filter and guard on
    traces = [regulate(agent, env, steps=200, seed=run) for run in range(10)]
    star = optimal_engagement(args.case)
    conv = np.array([t.converged for t in traces])
    print(f"converged decision {conv.mean():.3f} ± {conv.std():.3f} from starts "
          f"{', '.join(f'{t.initial_omega:.2f}' for t in traces)}; ω* = {star:.3f}")
    print(f"violations: {sum(t.violations for t in traces)}")

    base = EngagementEnv(scenario=args.case, safety=False)
    base.reset(seed=0, options={"initial_omega": 1.0})
    without = [base.step(np.array([1.0], np.float32))[4]["deviation"] for _ in range(200)]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    plot_regulation(out / "decisions.png", {args.case: traces}, {args.case: star}, "Algorithm 2 from random starts")
    plot_deviation(out / "deviation.png", {args.case: traces[0].deviation}, {args.case: without},
                   {args.case: env.scenario.rmse_limit})
    print(f"wrote {out / 'decisions.png'} and {out / 'deviation.png'}")


if __name__ == "__main__":
    main()
