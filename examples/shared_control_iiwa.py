"""Scenario I-1 at a fixed authority through the Pinocchio iiwa slave: fused command vs actual output.

Run:  python examples/shared_control_iiwa.py [--omega 0.6] [--seconds 20] [--out DIR]

The session loop fuses the two consoles by Eq. (1) at a constant ω, the iiwa
tracks the fused command with closed-loop IK at 1 kHz, and the figure shows the
expert, the trainee, the fused command X_R and the slave's actual output X_out.
"""

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from dualtrain.plotting import plot_trajectories  # noqa: E402
from shared_control.robot import SlaveRobot  # noqa: E402
from shared_control.scenarios import get_scenario  # noqa: E402
from shared_control.session import ArrayDevice, ConstantPolicy, SessionConfig, TrainingSession  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--omega", type=float, default=0.6, help="constant trainee authority in [0, 1]")
    parser.add_argument("--seconds", type=float, default=20.0, help="how much of the 200 s episode to run")
    parser.add_argument("--out", default="out/shared_control_iiwa", help="folder for the figures")
    args = parser.parse_args()

    sc = get_scenario("I-1")
    tr = sc.generate()
    n = int(args.seconds / sc.dt)
    robot = SlaveRobot()
    session = TrainingSession(
        SessionConfig(rmse_limit=sc.rmse_limit, rate_limit=10.0, initial_omega=args.omega),
        ArrayDevice(tr.expert[:n]), ArrayDevice(tr.trainee[:n]),
        policy=ConstantPolicy(args.omega), slave=robot,
    )
    windows = session.run()
    log = session.log()
    track = np.linalg.norm(log["output"] - log["fused"], axis=1)
    print(f"{len(windows)} windows, mean Δ/ε = {np.mean([w.delta for w in windows]) / sc.rmse_limit:.3f}")
    print(f"slave tracking error: mean {track.mean() * 1e6:.1f} µm, max {track.max() * 1e6:.1f} µm, "
          f"unreachable samples {robot.unreachable}")

    out = Path(args.out)
    plot_trajectories(out / "trajectories.png", expert=log["expert"], trainee=log["trainee"], fused=log["fused"],
                      output=log["output"], title=f"Case I-1 through the iiwa, ω = {args.omega}", overwrite=True)
    fig, ax = plt.subplots(2, 1, figsize=(9, 5), sharex=True)
    ax[0].plot(log["t"], log["error"] * 100, lw=0.8, label="‖X_out − X_E‖")
    ax[0].axhline(sc.rmse_limit * 100, color="r", ls="--", label="ε")
    ax[0].set_ylabel("deviation (cm)")
    ax[0].legend()
    ax[1].plot(log["t"], track * 1e3, lw=0.8)
    ax[1].set_ylabel("tracking error (mm)")
    ax[1].set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(out / "deviation.png", dpi=120)
    print(f"wrote {out / 'trajectories.png'} and {out / 'deviation.png'}")


if __name__ == "__main__":
    main()
