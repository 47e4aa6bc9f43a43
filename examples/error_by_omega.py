"""Where is a generalist wrong? Its signed error ω − ω* on probe trainees of its own distribution, by ω*.

The generalist's distribution of trainees (``rl.reproduce.generalist_env``: the trainee's ω* drawn in
[0.3, 1.0], its roughness, task, threshold and noise from the episode's seed) is probed at the validation set's
seven ω* (0.35–0.95), against the expert and against a desired trajectory, ``--draws`` times from seeds of their
own (from 1 000 000: above the training, validation and held-out trainees' seeds). Each agent runs from 0.1 and
0.9 of ζ, as the ω* selection runs it (``SelectionConfig``'s 60 decisions, the converged proposal the mean of the
last 20, no layers), and its error is the mean of the two starts. For each ω* the table gives the range over the
probe trainees of the agents' median error, and of the reward's optimum above ω* (``rl.optimum.reward_optimum``:
the constant the first agent's training reward, from its checkpoint, pays most for); an agent that learnt its
reward perfectly would sit there. docs/results.md reads the ten-seed run's agents this way: 26 s for ten agents
and two draws on 2 cores.

    python examples/error_by_omega.py AGENT [AGENT ...] [--members] [--draws 2] [--json FILE]

AGENT is a checkpoint or an ensemble's folder (``--members``: each member of a folder on its own).
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from rl.ensemble import MedianEnsemble
from rl.optimum import reward_optimum
from rl.reproduce import VALIDATION_OMEGAS, generalist_env, generalist_reward
from rl.reward import RewardConfig
from rl.selection import SelectionConfig
from rl.training import load_policy
from shared_control.observation import observation_of

PROBE_SEED = 1_000_000
"""Seeds of the probe trainees start here (validation uses 10 000 + 1000·seed + …, the held-out trainees
30 000 + 1000·seed + …)."""


def converged_error(policy, env, selection: SelectionConfig | None = None) -> float:
    """The mean over the selection's starts of the converged proposal (the mean of the last ``tail`` of ``steps``
    proposals, :class:`~rl.selection.SelectionConfig`'s) less ω*: the selection's rollout, its error signed."""
    selection = selection or SelectionConfig()
    steps, tail = selection.steps, selection.tail
    errors = []
    for w0 in selection.initial_omegas:
        obs, _ = env.reset(options={"same_trainee": True, "initial_omega": w0 * env.scenario.max_authority})
        proposed = []
        for _ in range(steps):
            obs, _, terminated, truncated, info = env.step(np.array([policy(obs)], np.float32))
            proposed.append(info["proposed"])
            if terminated or truncated:
                break
        errors.append(float(np.mean(proposed[-tail:])) - env.omega_star)
    return float(np.mean(errors))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("agents", nargs="+", help="checkpoints or ensemble folders")
    p.add_argument("--members", action="store_true", help="score each member of an ensemble folder on its own")
    p.add_argument("--draws", type=int, default=2, help="probe trainees per ω* and reference (default 2)")
    p.add_argument("--json", help="write every probe's errors to this file")
    a = p.parse_args()
    policies, names = [], []
    for path in a.agents:
        pol = load_policy(path)
        if a.members and isinstance(pol, MedianEnsemble):
            policies += list(pol.members)
            names += [f"{path}[{i}]" for i in range(len(pol))]
        else:
            policies.append(pol)
            names.append(path)
    observation = observation_of(policies[0])
    if any(observation_of(pol) != observation for pol in policies):
        p.error("the agents take different observations: probe them in separate runs")
    trained_on = getattr(policies[0], "metadata", {}).get("reward")  # the reward it trained on, if recorded
    reward = RewardConfig(**json.loads(trained_on)) if trained_on else generalist_reward()
    rows = []
    for d in range(a.draws):
        for j, fraction in enumerate((0.0, 1.0)):
            for i, w in enumerate(VALIDATION_OMEGAS):
                env = generalist_env(omega_range=(w, w), desired_fraction=fraction, observation=observation,
                                     seed=PROBE_SEED + 100 * d + 10 * j + i)
                env.reset()
                t, st = env.trainee_draw, env.config.resolved_settings
                optimum = reward_optimum(t.expert, t.trainee, t.desired, t.rmse_limit, reward, st.max_authority,
                                         st.window_samples)
                errors = [converged_error(pol, env) for pol in policies]
                rows.append({"omega_star": w, "desired": bool(fraction), "reward_offset": optimum - env.omega_star,
                             "errors": errors})
                print(f"ω* {w:.2f} {t.reference:8s}: reward optimum {optimum - env.omega_star:+.3f}, "
                      f"agents {' '.join(f'{e:+.3f}' for e in errors)}", flush=True)
    print("\n| ω* | agents' median ω − ω* (range over the probes) | the reward's optimum above ω* (range) |")
    print("|---|---|---|")
    for w in VALIDATION_OMEGAS:
        mine = [r for r in rows if r["omega_star"] == w]
        med = [float(np.median(r["errors"])) for r in mine]
        off = [r["reward_offset"] for r in mine]
        print(f"| {w:.2f} | {min(med):+.3f} to {max(med):+.3f} | {min(off):+.3f} to {max(off):+.3f} |")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"agents": names, "probes": rows}, f, indent=1)


if __name__ == "__main__":
    main()
