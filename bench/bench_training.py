"""Benchmark: our DDPG against Stable-Baselines3's DDPG at the same Table I settings on the same environment,
in the same run: environment steps per second, time for the paper's 40 000 steps (extrapolated from the
measured count), each one's final |ω − ω*|; the environment step alone, its share of our training time
(steps and resets, and the one-off set-up of the recording, which both agents get outside their timings);
the cost of a reset (p50 and max) for the population's, the non-stationary and a recorded trainee, and the
environment's share of training on the generalist's distribution with and without its resets;
a bf16-autocast run; and several seeds in one process with one batched learning step (``rl.batched``), side
by side with one seed: learning steps alone and whole training steps (each seed's environment step plus the
update) on the generalist's trainee distribution.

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


def reset_costs(resets: int) -> dict:
    """Seconds per ``reset`` for the trainees an agent trains on: the population's (the generalist's), the
    non-stationary training draws and a recording, with the material pool built (timed apart: a long training
    builds it once); each environment's first reset apart from the p50 and max of the ``resets`` after it."""
    import tempfile

    from shared_control import get_scenario
    from shared_control.operators import TASKS
    from shared_control.recording import Session, save_session
    from shared_control.scenarios import TraineePopulation, _task_material

    t0 = time.perf_counter()  # the material pool a long training builds once (its every entry), timed apart
    for task in TASKS:
        for seed in range(TraineePopulation.material_seeds):
            _task_material(task, 200.0, 1e-3, seed)
    out = {"pool_build_s": time.perf_counter() - t0}
    with tempfile.TemporaryDirectory() as tmp:
        tr = get_scenario(CASE).generate()
        rec = save_session(Session(t=tr.t, expert=tr.expert, trainee=tr.trainee), f"{tmp}/rec.npz")
        for name, kw in (("population", {"trainee": "distribution"}), ("nonstationary", {"trainee": "nonstationary"}),
                         ("recorded", {"trainee": str(rec), "rmse_limit": get_scenario(CASE).rmse_limit})):
            env = EngagementEnv(**kw)
            times = []
            for i in range(resets + 1):
                t0 = time.perf_counter()
                env.reset(seed=i)
                times.append(time.perf_counter() - t0)
            warm = np.array(times[1:])
            out[name] = {"first_ms": times[0] * 1e3, "p50_ms": float(np.median(warm)) * 1e3,
                         "max_ms": float(warm.max()) * 1e3, "resets": resets}
    return out


def ours_generalist(steps: int) -> dict:
    """Our training on the generalist's trainee distribution (a new trainee every episode, the default safety
    layers): the environment's share of training with its resets and without them."""
    env = EngagementEnv(trainee="distribution")
    env.reset(seed=0)  # the material pools, built once per process
    t0 = time.perf_counter()
    res = train(env, TRAINING_CONFIG, episodes=max(1, steps // 200), progress=False)
    secs = time.perf_counter() - t0
    return {"seconds": secs, "env_share": res.env_seconds / secs,
            "env_share_without_resets": (res.env_seconds - res.reset_seconds) / (secs - res.reset_seconds),
            "reset_share": res.reset_seconds / secs}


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


def torch_learn_step(updates: int) -> float:
    """Seconds per learning step of one seed with torch's closed-form step (``fused_step=False``): the peer of the
    compiled step (``rl.fused``) that one seed now takes, measured in the same run."""
    from dataclasses import replace

    from rl.ddpg import DDPG

    return _learning_seconds([DDPG(3, 1, replace(TRAINING_CONFIG, fused_step=False))], None, updates)


def _learning_seconds(agents, learn, updates: int) -> float:
    """Seconds per ``learn()`` (default: the one agent's update) once every agent's buffer holds two batches'
    worth of transitions, so that every update learns."""
    rng = np.random.default_rng(0)
    learn = learn or agents[0].update
    for a in agents:
        for _ in range(TRAINING_CONFIG.batch_size * 2):
            a.remember(rng.uniform(0, 1, 3), rng.uniform(0, 1, 1), rng.normal(), rng.uniform(0, 1, 3), False)
    learn()
    t0 = time.perf_counter()
    for _ in range(updates):
        learn()
    return (time.perf_counter() - t0) / updates


def batched(seeds: int, updates: int, overlap: bool = False) -> dict:
    """Seconds per learning step and per whole training step (each seed's environment step, its transition
    stored, then the learning step) for ``seeds`` seeds at once; 1 seed is the plain agent's own loop. With
    ``overlap``, each seed's update starts on the fused step's worker thread as soon as it has stepped, while the
    next seeds' environments step (``BatchedDDPG.begin_step``, what ``train_batched`` does by default).

    The buffers are filled first, so every step learns; the environments are reset before the clock starts
    (a generalist's reset draws and calibrates a new trainee: a per-episode cost, not a per-step one).
    """
    from rl.batched import BatchedDDPG
    from rl.ddpg import DDPG
    from rl.reproduce import generalist_env

    b = None
    if seeds == 1:
        agents = [DDPG(3, 1, TRAINING_CONFIG)]
        learn = agents[0].update
    else:
        b = BatchedDDPG(range(seeds), 3, 1, TRAINING_CONFIG)
        agents, learn = b.agents, b.update
    learn_s = _learning_seconds(agents, learn, updates)
    envs = [generalist_env() for _ in range(seeds)]
    obs = [env.reset(seed=i)[0] for i, env in enumerate(envs)]
    steps = min(updates, 150)  # within one 200-window episode: no reset inside the timing
    env_s = 0.0
    t0 = time.perf_counter()
    overlapped = 0
    for _ in range(steps):
        ov = overlap and b is not None and b.begin_step()
        t1 = time.perf_counter()
        for i, (env, a) in enumerate(zip(envs, agents)):
            act = a.act(obs[i], explore=True)
            o2, r, term, _, _ = env.step(act)
            a.remember(obs[i], act, r, o2, term)
            obs[i] = o2
            if ov:
                b.learn_seed(i)
        env_s += time.perf_counter() - t1
        if ov:
            b.end_step()
            overlapped += 1
        else:
            learn()
    whole = time.perf_counter() - t0
    taken_back = b.taken_back if b is not None else 0
    if b is not None:
        b.close()
    return {"learn_s": learn_s, "step_s": whole / steps, "env_share": env_s / whole, "overlapped": overlapped / steps,
            "taken_back": taken_back / (seeds * steps)}


def _interleaved(rounds: int, one_updates: int, eight_updates: int) -> tuple[dict, dict, dict]:
    """One seed, 8 seeds batched and 8 seeds overlapped, measured in turn ``rounds`` times (a shared VM's slow
    spells then fall on all three alike); each figure the median of its rounds."""
    runs: list[list[dict]] = [[], [], []]
    for _ in range(rounds):
        runs[0].append(batched(1, one_updates))
        runs[1].append(batched(8, eight_updates))
        runs[2].append(batched(8, eight_updates, overlap=True))
    return tuple({k: float(np.median([r[k] for r in rs])) for k in rs[0]} for rs in runs)


def _warm_up() -> None:
    """Pay torch's one-off costs (the optimiser module imports torch._dynamo, ~1 s) outside both timings."""
    p = torch.zeros(4, requires_grad=True)
    p.sum().backward()
    torch.optim.Adam([p], lr=1e-4).step()


def run(quick: bool = False, steps: int | None = None) -> dict:
    n = steps or (2000 if quick else 10000)
    _warm_up()
    e = min(env_step_us(200 if quick else 1000) for _ in range(1 if quick else 3))  # the least of 3: its own cost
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
    resets = reset_costs(10 if quick else 40)  # first: it times the material pool's one-off build
    g = ours_generalist(n)
    r.update({"generalist_env_share": g["env_share"], "generalist_env_share_without_resets":
              g["env_share_without_resets"], "generalist_reset_share": g["reset_share"], "resets": resets})
    if torch.backends.mkldnn.is_available():
        c = ours(max(n // 4, 400), bf16=True)
        r["ours_bf16_steps_per_s"] = c["steps"] / c["seconds"]
    one, eight, over = _interleaved(1 if quick else 3, 100 if quick else 400, 50 if quick else 200)
    torch_s = torch_learn_step(100 if quick else 400)
    r.update({"batched_seeds": 8, "one_seed_learn_ms": one["learn_s"] * 1e3,
              "one_seed_torch_learn_ms": torch_s * 1e3, "fused_learn_speedup": torch_s / one["learn_s"],
              "eight_seeds_learn_ms": eight["learn_s"] * 1e3,
              "one_seed_step_ms": one["step_s"] * 1e3, "eight_seeds_step_ms": eight["step_s"] * 1e3,
              "eight_seeds_learn_over_one": eight["learn_s"] / one["learn_s"],
              "eight_seeds_step_over_one": eight["step_s"] / one["step_s"],
              "eight_seeds_env_share": eight["env_share"],
              "eight_seeds_overlapped_share": over["overlapped"],  # 0 on one CPU: no worker thread to overlap on
              "eight_seeds_overlapped_step_ms": over["step_s"] * 1e3,
              "eight_seeds_overlapped_step_over_one": over["step_s"] / one["step_s"],
              "eight_seeds_overlapped_env_share": over["env_share"],
              "eight_seeds_overlapped_taken_back": over["taken_back"],  # updates the stepping thread ran itself
              "batched_per_agent_vs_sb3": 8 * one["step_s"] / eight["step_s"] * r["train_speedup_vs_sb3"],
              "overlapped_per_agent_vs_sb3": 8 * one["step_s"] / over["step_s"] * r["train_speedup_vs_sb3"]})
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
    print(f"  on the generalist's trainee distribution: environment {r['generalist_env_share'] * 100:.1f} % of "
          f"training with its resets, {r['generalist_env_share_without_resets'] * 100:.1f} % without "
          f"(resets {r['generalist_reset_share'] * 100:.1f} %)")
    print(f"  material pool (built once per process): {r['resets']['pool_build_s']:.2f} s")
    for name, c in r["resets"].items():
        if not isinstance(c, dict):
            continue
        print(f"  reset, {name:13s} p50 {c['p50_ms']:6.1f} ms  max {c['max_ms']:6.1f} ms  (first of the process "
              f"{c['first_ms']:6.0f} ms; {c['resets']} resets)")
    if "ours_bf16_steps_per_s" in r:
        print(f"  ours with bf16 autocast {r['ours_bf16_steps_per_s']:.1f} steps/s")
    print(f"  one seed's learning step: compiled {r['one_seed_learn_ms']:.2f} ms, torch's closed-form step "
          f"{r['one_seed_torch_learn_ms']:.2f} ms ({r['fused_learn_speedup']:.2f}x)")
    print(f"  8 seeds in one batched step: learning {r['eight_seeds_learn_ms']:.2f} ms vs one seed's "
          f"{r['one_seed_learn_ms']:.2f} ms ({r['eight_seeds_learn_over_one']:.2f}x); whole training step "
          f"{r['eight_seeds_step_ms']:.2f} ms vs {r['one_seed_step_ms']:.2f} ms "
          f"({r['eight_seeds_step_over_one']:.2f}x, "
          f"environments {r['eight_seeds_env_share'] * 100:.0f} % of it); per agent "
          f"{r['batched_per_agent_vs_sb3']:.1f}x SB3's throughput")
    print(f"  8 seeds, each seed's update beside the next seeds' environment steps "
          f"({r['eight_seeds_overlapped_share'] * 100:.0f} % of the steps overlapped, "
          f"{r['eight_seeds_overlapped_taken_back'] * 100:.0f} % of the updates run by the stepping thread at the "
          "step's end): whole training step "
          f"{r['eight_seeds_overlapped_step_ms']:.2f} ms ({r['eight_seeds_overlapped_step_over_one']:.2f}x one "
          f"seed's); per agent {r['overlapped_per_agent_vs_sb3']:.1f}x SB3's throughput")


def _steps_option(parser) -> None:
    parser.add_argument("--steps", type=int, default=None, help="training steps measured for each (default 10000)")


if __name__ == "__main__":
    bench_main(__doc__, run, report, _steps_option)
