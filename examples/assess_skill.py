"""Assess a trainee against the expert: estimate derivatives, score Eqs. (3b)-(5), plot.

Run:  python examples/assess_skill.py [SESSION.csv|.npz] [--out DIR]

Without a file it makes a pair of synthetic trajectories: an expert tracing a
circle in minimum-jerk strokes, and a trainee who lags, wanders and trembles.
"""

import argparse
from pathlib import Path

import numpy as np

from dualtrain.plotting import plot_trajectories
from estimation import estimate_kinematics
from shared_control import Session, assess_skill, ldlj, load_session, sparc
from shared_control.settings import DEFAULT_SETTINGS


def synthetic_pair(duration=20.0, dt=DEFAULT_SETTINGS.dt, seed=0) -> Session:
    """An expert on a 5 cm circle and a less skilled trainee following it."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration, dt)
    s = t / duration
    phase = 2 * np.pi * 3 * (10 * s**3 - 15 * s**4 + 6 * s**5)  # three turns, minimum-jerk timing
    expert = np.stack([0.05 * np.cos(phase), 0.05 * np.sin(phase), 0.01 * np.sin(phase / 3)], axis=1)
    lag = int(0.15 / dt)  # 150 ms reaction lag
    trainee = np.vstack([np.repeat(expert[:1], lag, axis=0), expert[:-lag]])
    wander = np.stack([np.sin(2 * np.pi * 0.4 * t + 1), np.cos(2 * np.pi * 0.3 * t), np.sin(2 * np.pi * 0.2 * t)], 1)
    tremor = np.sin(2 * np.pi * 9.5 * t)[:, None] * np.array([1.0, 0.7, 0.4])
    trainee = trainee + 0.004 * wander + 2e-5 * tremor
    noise = rng.normal(0.0, 1e-5, (2, t.size, 3))  # Omega.3-class console noise
    return Session(t=t, expert=expert + noise[0], trainee=trainee + noise[1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("session", nargs="?", help="recorded session (CSV or NPZ); synthetic if omitted")
    parser.add_argument("--out", default="out/assess_skill", help="folder for the figure")
    args = parser.parse_args()

    session = load_session(args.session) if args.session else synthetic_pair()
    dt = session.dt
    kin_e = estimate_kinematics(session.expert, dt)  # Kalman filter + RTS smoother
    kin_t = estimate_kinematics(session.trainee, dt)
    a = assess_skill(kin_e, kin_t)

    print(f"Φ_ϱ = {a.phi_path:.3f}  (path length: expert {a.path_expert:.3f} m, trainee {a.path_trainee:.3f} m)")
    print(f"Φ_ν = {a.phi_jerk:.3f}  (cumulative jerk: expert {a.jerk_expert:.3g}, trainee {a.jerk_trainee:.3g})")
    print(f"Φ_Δ = {a.phi:.3f}")
    for name, kin in (("expert", kin_e), ("trainee", kin_t)):
        print(f"{name:8s} SPARC {sparc(kin.speed, 1 / dt):7.3f}   LDLJ {ldlj(kin):7.3f}")

    out = Path(args.out)
    png = plot_trajectories(out / "trajectories.png", expert=session.expert, trainee=session.trainee,
                            desired=session.desired, title=f"Φ_Δ = {a.phi:.3f}", overwrite=True)
    print(f"wrote {png}")


if __name__ == "__main__":
    main()
