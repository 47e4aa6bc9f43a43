"""What engagement costs in cuts behind the default layers, for proposals that know each window's bound.

On the seven held-out non-stationary trainees, behind the input watchdog, the predictive filter and the
budget guard, from ω = 0:

* always the maximum (constant ζ), the baseline;
* the clairvoyant bound b_k scaled by 0.8 … 3 (a proposal that knew the truth and erred by that factor);
* schedules chosen in hindsight, window by window, among those scales: at each price of a cut sample, each
  window takes the scale whose run gave it the most ω less the price of its cuts; the schedule is then run.

Each row gives the mean engagement efficiency η = Σω / Σb_k, its gap to always-maximum's, the layers' cuts
(samples the guard cut plus samples the filter held ω below the proposal) and their share of
always-maximum's.  No causal policy knows b_k, so a target beyond these points asks an agent to beat
proposals far better informed than itself (good schedules, not proven the best of all).

    python examples/engagement_frontier.py [--windows 200] [--seed 0] [--workers 2]
"""

from __future__ import annotations

import argparse
from functools import partial

from dualtrain.executor import EngineConfig, run_cells
from rl.ceiling import frontier, frontier_table, hindsight_frontier
from shared_control.nonstationary import heldout_trainees


def _scaled(model, windows: int, seed: int) -> list[dict]:
    return frontier([model], steps=windows, seed=seed)


def _hindsight(model, windows: int, seed: int) -> list[dict]:
    return hindsight_frontier([model], steps=windows, seed=seed)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--windows", type=int, default=200, help="decision windows per trainee (default 200)")
    ap.add_argument("--seed", type=int, default=0, help="which held-out trainees (default 0)")
    ap.add_argument("--workers", type=int, default=2, help="processes, one trainee each at a time (default 2)")
    args = ap.parse_args()
    models = heldout_trainees(7, args.seed)
    engine = EngineConfig(workers=args.workers)
    print(f"held-out trainees: {', '.join(m.kind for m in models)}; {args.windows} windows each, from ω = 0, "
          "behind watchdog + filter + guard\n")
    for title, fn in (("The clairvoyant bound, scaled", _scaled), ("Schedules chosen in hindsight", _hindsight)):
        parts = run_cells(partial(fn, windows=args.windows, seed=args.seed), models, engine, desc=title)
        print(f"### {title}\n")
        print("\n".join(frontier_table([r for part in parts for r in part])) + "\n")


if __name__ == "__main__":
    main()
