"""How much engagement the safety layers leave on non-stationary trainees, whatever the policy proposes.

Regulates the held-out non-stationary trainees (one of each kind) with three proposals:

* "always the maximum" (constant ζ), the baseline every agent is shown beside;
* the *clairvoyant* proposal, the window's own bound b_k, which no causal policy can know;
* the previous window's bound, a causal rule by hand;

behind the default layers (watchdog, predictive filter, budget guard), behind the guard alone, behind the
filter alone, and without layers, and prints the engagement efficiency η = Σω / Σb_k of each with the
windows over ε, the guard's cut samples, the samples the filter held ω below the proposal and the
within-window variation of ω.  What no proposal can beat behind a stack bounds what an agent can add to it.
`dualtrain reproduce` writes the same table into its results.

    python examples/engagement_ceiling.py [--windows 200] [--seed 0] [--per-trainee]
"""

from __future__ import annotations

import argparse

from rl.ceiling import layers_table, score_trainee, summarize_layers
from shared_control.nonstationary import heldout_trainees


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--windows", type=int, default=200, help="decision windows per trainee (default 200)")
    ap.add_argument("--seed", type=int, default=0, help="which held-out trainees (default 0)")
    ap.add_argument("--per-trainee", action="store_true", help="also print each trainee's rows")
    args = ap.parse_args()
    models = heldout_trainees(7, args.seed)
    print(f"η on the held-out trainees ({', '.join(m.kind for m in models)}), {args.windows} windows each, "
          "from ω = 0\n")
    rows = []
    for m in models:
        rows += score_trainee(m, args.windows, args.seed)
        if args.per_trainee:
            for r in rows[-12:]:
                print(f"{r['trainee']:9s} {r['stack']:40s} {r['proposal']:16s} η {r['efficiency']:.3f}  "
                      f"guard {r['guard_samples']:6d}  filter {r['filter_samples']:6d}  "
                      f"Σ|Δω| {r['omega_variation']:.3f}  over ε {r['violations']}", flush=True)
    print("\n".join(layers_table(summarize_layers(rows))))


if __name__ == "__main__":
    main()
