"""Benchmark: our DDPG against Stable-Baselines3's DDPG at the same Table I settings on the same environment,
in the same run: environment steps per second, time for the paper's 40 000 steps (extrapolated from the
measured count), each one's final |ω − ω*|; the environment step alone, its share of our training time
(steps and resets, and the one-off set-up of the recording, which both agents get outside their timings);
and a bf16-autocast run.

Run:  python bench/bench_training.py [--steps N] [--json FILE] [--quick]
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import torch
from common import bench_main

from rl import EngagementEnv, optimal_engagement, regulate, train
from rl.reproduce import TRAINING_CONFIG

CASE = "II-2"


def env_step_us(steps: int) -> float:
    env = EngagementEnv(scenario=CASE, safety=False)
    env.reset(seed=0)
    t0 = time.perf_counter()
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(np.array([0.5], np.float32))
        if term or trunc:
            env.reset()
    return (time.perf_counter() - t0) / steps * 1e6


def _prepared_env() -> tuple[EngagementEnv, float]:
    """A fresh training environment and the seconds of its one-off set-up (the recording's skill trace and ω*,
    computed at the first reset and kept for every later episode); the set-up is the same for both agents."""
    env = EngagementEnv(scenario=CASE, safety=False)
    t0 = time.perf_counter()
    env.reset(seed=0)
    env.step(np.array([0.5], np.float32))
    return env, time.perf_counter() - t0


def ours(steps: int, bf16: bool = False) -> dict:
    env, setup = _prepared_env()
    cfg = replace(TRAINING_CONFIG, bf16=bf16)
    t0 = time.perf_counter()
    res = train(env, cfg, episodes=max(1, steps // 200), progress=False)
    secs = time.perf_counter() - t0
    conv = regulate(res.agent, EngagementEnv(scenario=CASE), 100, seed=0).converged
    return {"seconds": secs, "steps": steps, "env_seconds": res.env_seconds, "learn_seconds": res.learn_seconds,
            "setup_seconds": setup, "final_error": abs(conv - optimal_engagement(CASE))}


def sb3(steps: int) -> dict:
    from stable_baselines3 import DDPG as SB3DDPG
    from stable_baselines3.common.noise import OrnsteinUhlenbeckActionNoise

    cfg = TRAINING_CONFIG
    env, _ = _prepared_env()
    noise = OrnsteinUhlenbeckActionNoise(np.zeros(1), np.full(1, cfg.ou_sigma), theta=cfg.ou_theta, dt=1.0)
    torch.set_num_threads(cfg.threads)
    model = SB3DDPG("MlpPolicy", env, learning_rate=cfg.actor_lr, buffer_size=cfg.buffer_size,
                    learning_starts=cfg.learning_starts, batch_size=cfg.batch_size, tau=cfg.tau, gamma=cfg.gamma,
                    train_freq=1, gradient_steps=1, action_noise=noise,
                    policy_kwargs={"net_arch": list(cfg.hidden)}, seed=cfg.seed, device="cpu", verbose=0)
    t0 = time.perf_counter()
    model.learn(total_timesteps=steps)
    secs = time.perf_counter() - t0

    def policy(obs):
        a, _ = model.predict(obs, deterministic=True)
        return float(a[0])

    conv = regulate(policy, EngagementEnv(scenario=CASE), 100, seed=0).converged
    return {"seconds": secs, "steps": steps, "final_error": abs(conv - optimal_engagement(CASE))}


def _warm_up() -> None:
    """Pay torch's one-off costs (the optimiser module imports torch._dynamo, ~1 s) outside both timings."""
    p = torch.zeros(4, requires_grad=True)
    p.sum().backward()
    torch.optim.Adam([p], lr=1e-4).step()


def run(quick: bool = False, steps: int | None = None) -> dict:
    n = steps or (2000 if quick else 10000)
    _warm_up()
    e = env_step_us(200 if quick else 1000)
    a = ours(n)
    b = sb3(n)
    r = {
        "case": CASE,
        "measured_steps": n,
        "env_step_us": e,
        "ours_steps_per_s": n / a["seconds"],
        "sb3_steps_per_s": n / b["seconds"],
        "ours_40k_s": a["seconds"] * 40000 / n,
        "sb3_40k_s": b["seconds"] * 40000 / n,
        "train_speedup_vs_sb3": b["seconds"] / a["seconds"],
        "ours_final_abs_error": a["final_error"],
        "sb3_final_abs_error": b["final_error"],
        "env_share_of_training": a["env_seconds"] / a["seconds"],
        "env_setup_s": a["setup_seconds"],
        # the paper's 40 000 steps: the one-off set-up plus the measured per-step costs
        "env_share_40k": (a["setup_seconds"] + a["env_seconds"] * 40000 / n)
        / (a["setup_seconds"] + a["seconds"] * 40000 / n),
        "env_share_measured_with_setup": (a["setup_seconds"] + a["env_seconds"]) / (a["setup_seconds"] + a["seconds"]),
    }
    if torch.backends.mkldnn.is_available():
        c = ours(max(n // 4, 400), bf16=True)
        r["ours_bf16_steps_per_s"] = c["steps"] / c["seconds"]
    return r


def report(r: dict) -> None:
    print(f"case {r['case']}, {r['measured_steps']} training steps each, Table I settings, CPU")
    print(f"  environment step alone           {r['env_step_us']:8.0f} us")
    print(f"  ours  {r['ours_steps_per_s']:7.1f} steps/s  -> 40k steps in {r['ours_40k_s']:6.0f} s   "
          f"final |ω−ω*| {r['ours_final_abs_error']:.3f}")
    print(f"  SB3   {r['sb3_steps_per_s']:7.1f} steps/s  -> 40k steps in {r['sb3_40k_s']:6.0f} s   "
          f"final |ω−ω*| {r['sb3_final_abs_error']:.3f}")
    print(f"  speed-up vs SB3 {r['train_speedup_vs_sb3']:.2f}x")
    print(f"  environment share of our training: {r['env_share_of_training'] * 100:.1f} % of the measured steps "
          f"(resets and steps); with the one-off set-up ({r['env_setup_s']:.2f} s, the recording's skill trace) "
          f"{r['env_share_measured_with_setup'] * 100:.1f} %, over the paper's 40 000 steps "
          f"{r['env_share_40k'] * 100:.1f} %")
    if "ours_bf16_steps_per_s" in r:
        print(f"  ours with bf16 autocast {r['ours_bf16_steps_per_s']:.1f} steps/s")


def _steps_option(parser) -> None:
    parser.add_argument("--steps", type=int, default=None, help="training steps measured for each (default 10000)")


if __name__ == "__main__":
    bench_main(__doc__, run, report, _steps_option)
