"""The budget guard's planned ramp-down, sample by sample: ω, the command's step and the window's budget.

Run:  python examples/guard_rampdown.py [--scenario I-1] [--out DIR]

An always-maximum policy behind the budget guard alone (no predictive filter, so the guard has to act).
When the window's remaining budget reaches the worst-case cost of a ramp-down, the guard starts one: ω
falls within the command-continuity contract instead of in one sample, the command's step stays under
‖ΔX_ref‖ + v_max·dt, and the spent budget ends at or below M·ε². Each proposal that passes the guard's
check again ends the ramp-down early, so ω descends along the budget rather than all the way at once.
"""

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from safety import default_layers  # noqa: E402
from shared_control import ConstantPolicy, build_session, get_scenario  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", default="I-1", help="built-in case (default I-1)")
    parser.add_argument("--out", default="out/guard_rampdown", help="folder for the figure")
    args = parser.parse_args()

    sc = get_scenario(args.scenario)
    session = build_session(sc, policy=ConstantPolicy(1.0), safety=default_layers(sc.rmse_limit, filter=False))
    windows = session.run(windows=20)
    log = session.log()
    M, dt, eps = sc.window_samples, sc.dt, sc.rmse_limit
    def ramp_of(index):
        """(start, end) of the window's largest ramp-down that ends inside it, from its peak ω to 0."""
        w = log["omega"][index * M : (index + 1) * M]
        peak = int(w.size - 1 - np.argmax(w[::-1]))  # the last sample at the window's highest ω
        zero = np.flatnonzero(w[peak:] <= 0.0)
        return (peak + 1, peak + int(zero[0])) if zero.size and peak > 0 else None

    # the window in which the guard brought the highest authority down to 0
    drops = {w.index: float(log["omega"][w.index * M : (w.index + 1) * M].max()) for w in windows
             if w.guard_samples > 0 and ramp_of(w.index) is not None}
    if not drops:
        raise SystemExit(f"the guard never acted in the first {len(windows)} windows of {args.scenario}")
    cut = windows[max(drops, key=drops.get)]
    used = [w.delta ** 2 / eps ** 2 for w in windows if w.guard_samples > 0]
    print(f"the guard acted in {len(used)} of {len(windows)} windows; they used {np.mean(used):.2f} of their budget "
          f"on average (the rest is the price of the worst-case ramp-down reserve)")
    k0 = cut.index * M
    sl = slice(k0, k0 + M)
    t = log["t"][sl] - log["t"][k0]
    omega = log["omega"][sl]
    err = log["fused"][sl] - log["reference"][sl]
    spent = np.cumsum(np.einsum("ij,ij->i", err, err)) / (M * eps * eps)  # Σ‖X_R − X_ref‖² / (M ε²)
    idx = np.arange(k0, k0 + M)
    prev = np.maximum(idx - 1, 0)  # the step into each sample (0 for the session's first)
    step = np.linalg.norm(log["fused"][idx] - log["fused"][prev], axis=1)
    ref_step = np.linalg.norm(log["reference"][idx] - log["reference"][prev], axis=1)
    contract = ref_step + session.config.continuity.v_max * dt
    start, end = ramp_of(cut.index)
    print(f"window {cut.index}: ramp-down from ω = {omega[start - 1]:.3f} at t = {t[start]:.3f} s to 0 at "
          f"t = {t[end]:.3f} s ({(end - start) * dt * 1e3:.0f} ms); budget spent {spent[-1]:.3f} of 1; "
          f"largest step {step.max() * 1e3:.3f} mm = {np.max(step / contract):.2f} of the contract")

    fig, ax = plt.subplots(3, 1, figsize=(10, 7.5), sharex=True)
    ax[0].plot(t, omega, color="tab:blue")
    ax[0].set_ylabel("applied ω")
    ax[1].plot(t, step * 1e3, color="tab:green", lw=0.8, label="‖ΔX_R‖")
    ax[1].plot(t, contract * 1e3, color="k", ls="--", lw=1, label="contract ‖ΔX_ref‖ + v_max dt")
    ax[1].set_ylabel("command step (mm/sample)")
    ax[1].legend(loc="upper right", fontsize=8)
    ax[2].plot(t, spent, color="tab:red", label="spent")
    ax[2].axhline(1.0, color="k", ls="--", lw=1, label="M ε²")
    ax[2].set_ylabel("budget spent / M ε²")
    ax[2].set_xlabel(f"time in window {cut.index} (s)")
    ax[2].legend(loc="lower right", fontsize=8)
    for a in ax:
        a.axvspan(t[start], t[end], color="0.85", zorder=0)
    ax[0].set_title(f"Case {args.scenario}: the guard's planned ramp-down (always-maximum policy, guard only)")
    fig.tight_layout()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    fig.savefig(out / "guard_rampdown.png", dpi=120)
    print(f"wrote {out / 'guard_rampdown.png'}")


if __name__ == "__main__":
    main()
