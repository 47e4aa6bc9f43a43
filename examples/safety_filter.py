"""An always-maximum policy on scenario II-2, with and without the safety filter and guard.

Run:  python examples/safety_filter.py [--out DIR]

The trainee of case II-2 (skill 0.40) gets all the authority the agent can
give. Without the safety layers the deviation breaks the expert's limit
ε = 0.15 cm in many windows; with them, the filter lowers ω window by window
and the guard cuts it sample by sample, and no window exceeds ε.
"""

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from safety import default_layers  # noqa: E402
from shared_control import ConstantPolicy, build_session, get_scenario  # noqa: E402


def run(filtered: bool):
    sc = get_scenario("II-2")
    layers = default_layers(sc.rmse_limit, filter=filtered, guard=filtered)
    session = build_session(sc, policy=ConstantPolicy(1.0), safety=layers)
    windows = session.run()
    return sc, windows, session.log()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="out/safety_filter", help="folder for the figure")
    args = parser.parse_args()

    fig, ax = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    for filtered, color in ((False, "tab:red"), (True, "tab:blue")):
        sc, windows, log = run(filtered)
        t = np.array([w.index for w in windows]) * sc.window
        delta = np.array([w.delta for w in windows]) / sc.rmse_limit
        label = "with filter + guard" if filtered else "without"
        print(f"{label:20s} violations {int((delta > 1 + 1e-9).sum()):3d}/{len(windows)}   "
              f"worst Δ/ε {delta.max():.3f}   mean ω {log['omega'].mean():.3f}   "
              f"filter interventions {sum(w.intervened for w in windows)}")
        ax[0].step(t, delta, where="post", color=color, label=label)
        ax[1].plot(log["t"], log["omega"], color=color, lw=0.8, label=label)
    ax[0].axhline(1.0, color="k", ls="--", lw=1, label="ε")
    ax[0].set_ylabel("window RMSE Δ / ε")
    ax[0].legend()
    ax[1].set_ylabel("applied authority ω")
    ax[1].set_xlabel("time (s)")
    ax[0].set_title("Case II-2, always-maximum policy")
    fig.tight_layout()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    fig.savefig(out / "safety_filter.png", dpi=120)
    print(f"wrote {out / 'safety_filter.png'}")


if __name__ == "__main__":
    main()
