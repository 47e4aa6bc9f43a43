import json

import numpy as np
import pytest
import torch

from dualtrain.cli import main
from rl import DDPGConfig, EngagementEnv, optimal_engagement, regulate, train
from rl.ddpg import DDPG


@pytest.fixture
def few_validation_trainees(monkeypatch):
    """Selection on 3 of the 14 validation trainees (one against a desired trajectory), for the tests of what is
    recorded around the choice; the choice itself is tested in test_selection and test_background_selection.
    In-process selection only (the lambda does not pickle): trainings as short as these tests' select there."""
    import rl.reproduce

    every = rl.reproduce.validation_envs
    monkeypatch.setattr(rl.reproduce, "validation_envs", lambda *a, **k: every(*a, **k)[::5])


def test_train_writes_a_log_and_regulate_returns_a_trace(tmp_path):
    env = EngagementEnv(scenario="I-1", episode_windows=10, safety=False)
    cfg = DDPGConfig(batch_size=16, learning_starts=16, hidden=(32,))
    res = train(env, cfg, episodes=3, progress=False, log_csv=tmp_path / "log.csv")
    lines = (tmp_path / "log.csv").read_text().splitlines()
    assert lines[0].startswith("episode,steps,return,mean_decision") and len(lines) == 4
    assert len(res.episodes) == 3 and res.agent.learn_steps > 0
    tr = regulate(res.agent, EngagementEnv(scenario="I-1", episode_windows=10), steps=10, initial_omega=0.3)
    assert tr.initial_omega == 0.3 and len(tr.proposed) == 10 and tr.violations == 0
    assert np.all((tr.proposed >= 0) & (tr.proposed <= 1))


def test_cli_train_and_regulate(tmp_path, capsys):
    out = tmp_path / "agent"
    assert main(["train", "--scenario", "I-2", "--episodes", "2", "--steps", "5", "--out", str(out),
                 "--no-progress"]) == 0
    ckpt = out / "agent.safetensors"
    assert ckpt.exists() and (out / "training.png").exists()
    assert main(["train", "--scenario", "I-2", "--episodes", "1", "--steps", "5", "--out", str(out),
                 "--no-progress"]) == 2  # never overwrites without --force
    assert main(["regulate", str(ckpt), "--scenario", "I-2", "--runs", "2", "--steps", "5",
                 "--out", str(tmp_path / "reg")]) == 0
    text, summary = capsys.readouterr().out, json.loads((tmp_path / "reg" / "summary.json").read_text())
    assert ("converged decision" in text) == summary["converged"] != ("did not converge" in text)
    (tmp_path / "bad.safetensors").write_bytes(b"garbage")
    assert main(["regulate", str(tmp_path / "bad.safetensors"), "--out", str(tmp_path / "r2")]) == 2


@pytest.mark.slow
def test_short_training_on_a_stationary_case_converges_near_the_optimum():
    from rl.reproduce import TRAINING_CONFIG

    env = EngagementEnv(scenario="II-2", safety=False)
    res = train(env, TRAINING_CONFIG, episodes=120, progress=False)
    star = optimal_engagement("II-2")
    conv = [regulate(res.agent, EngagementEnv(scenario="II-2"), 100, seed=s).converged for s in range(3)]
    assert max(abs(c - star) for c in conv) < 0.05


@pytest.mark.slow
def test_reproduce_quick_per_case_one_case(tmp_path):
    import json

    assert main(["reproduce", "--quick", "--per-case", "--cases", "II-1", "--out", str(tmp_path),
                 "--no-progress"]) == 0
    data = json.loads((tmp_path / "results.json").read_text())
    row = data["cases"][0]
    for key in ("case", "rmse_limit", "target_skill", "measured_skill", "paper_omega", "omega_star",
                "agent_omega_mean", "agent_omega_std", "final_rmse_over_limit", "violations"):
        assert key in row
    assert row["violations"] == 0
    assert DDPG.load(tmp_path / "agent_II-1.safetensors").metadata["case"] == "II-1"
    from shared_control.argtypes import writes

    written = [str(f.relative_to(tmp_path)) for f in tmp_path.rglob("*") if f.is_file()]
    assert len(written) >= 6 and [w for w in written if not writes("reproduce", w)] == []  # the docs' registry


def test_reproduce_trains_and_records_the_recipe_it_was_given(tmp_path, few_validation_trainees):
    """Two forecast agents trained together behind the layers, each snapshot chosen by engagement, deployed as their
    median: the ensemble takes eight inputs, each member records its seed and kept episode, results.json and
    results.md say how it was trained, and the selection ran behind the layers."""
    import json

    from dualtrain.reproduce import reproduce
    from rl.ensemble import MedianEnsemble
    from rl.reproduce import GeneralistRecipe
    from shared_control.argtypes import writes

    recipe = GeneralistRecipe(observation="forecast", behind_layers=True, nonstationary_fraction=0.5, cut_cost=0.1,
                              selection="engagement", members=2)
    reproduce(tmp_path, cases=["II-1"], episodes=2, runs=1, steps=10, progress=False, recipe=recipe, workers=1)
    data = json.loads((tmp_path / "results.json").read_text())
    assert data["meta"]["recipe"] == {"observation": "forecast", "behind_layers": True,
                                      "nonstationary_fraction": 0.5, "cut_cost": 0.1, "swing_cost": 0.0,
                                      "selection": "engagement", "violation_excess": None,
                                      "violation_penalty": None, "members": 2}
    ens = MedianEnsemble.load(tmp_path / "agent_generalist")
    assert len(ens) == 2 and ens.obs_dim == 8 and json.loads(ens.metadata["recipe"]) == data["meta"]["recipe"]
    assert ens.metadata["seeds"] == "0,1" and ens.metadata["selected_episodes"] == "2,2"
    assert [m.metadata["seed"] for m in ens.members] == ["0", "1"]  # each member's own seed and kept episode
    assert [m.metadata["selected_episode"] for m in ens.members] == ["2", "2"]
    assert not (tmp_path / "agent_generalist.safetensors").exists()
    sel = data["meta"]["selection"]
    assert sel["episode"] == [2, 2] and [m["seed"] for m in sel["members"]] == [0, 1]
    assert 0.0 <= sel["validation_worst_error"] <= 2.0  # 1 − η plus the priced cuts
    text = (tmp_path / "results.md").read_text()
    assert "behind the default layers, the forecast observation, 50% of its trainees non-stationary" in text
    assert "chosen by engagement behind the layers; the median of 2 generalists trained together" in text
    for seed in (0, 1):
        assert (tmp_path / "figures" / f"training_generalist_seed{seed}.png").stat().st_size > 0
    written = [str(f.relative_to(tmp_path)) for f in tmp_path.rglob("*") if f.is_file()]
    assert [w for w in written if not writes("reproduce", w)] == []  # the docs' registry


def test_a_rerun_of_the_other_layout_leaves_nothing_of_the_earlier_agent(tmp_path):
    """``--force`` from one agent to an ensemble or back: what the earlier layout saved goes before the new agent
    is saved (an ensemble's folder only when it holds its manifest)."""
    from dualtrain.reproduce import _remove_other_layout
    from rl.ensemble import ENSEMBLE_MANIFEST

    (tmp_path / "figures").mkdir()
    for name in ("agent_generalist.safetensors", "figures/training_generalist.png"):
        (tmp_path / name).write_bytes(b"an older run's")
    _remove_other_layout(tmp_path, ensemble=True)
    assert not list(tmp_path.rglob("*.safetensors")) and not list(tmp_path.rglob("*.png"))
    folder = tmp_path / "agent_generalist"
    folder.mkdir()
    (folder / ENSEMBLE_MANIFEST).write_text("{}")
    (tmp_path / "figures" / "training_generalist_seed3.png").write_bytes(b"png")
    _remove_other_layout(tmp_path, ensemble=False)
    assert not folder.exists() and not list((tmp_path / "figures").iterdir())
    folder.mkdir()
    (folder / "notes.txt").write_text("not an ensemble")
    _remove_other_layout(tmp_path, ensemble=False)  # a folder without the manifest is not ours: kept
    assert (folder / "notes.txt").is_file()
    # per case after a generalist (the default's ensemble and one agent's files), and a generalist after per case
    (folder / "notes.txt").unlink()
    (folder / ENSEMBLE_MANIFEST).write_text("{}")
    generalist = ["agent_generalist.safetensors", "training_generalist.csv", "figures/training_generalist.png",
                  "figures/training_generalist_seed0.png"]
    for name in generalist:
        (tmp_path / name).write_bytes(b"an older run's")
    _remove_other_layout(tmp_path, ensemble=False, per_case=True)
    assert not folder.exists() and [n for n in generalist if (tmp_path / n).exists()] == []
    cases = ["agent_I-1.safetensors", "training_III-2.csv", "figures/training_II-3.png"]
    for name in cases:
        (tmp_path / name).write_bytes(b"an older run's")
    _remove_other_layout(tmp_path, ensemble=True)
    assert [n for n in cases if (tmp_path / n).exists()] == []


def test_the_main_job_deploys_five_generalists_by_default_and_one_agent_per_case(tmp_path, monkeypatch):
    """reproduce() without a recipe trains MAIN_JOB_MEMBERS generalists together, with the main job's swing cost; per
    case, one agent each the paper's way (the per-case refusal of --members > 1 does not fire on the default)."""
    import dualtrain.reproduce as main_job
    from rl.reproduce import MAIN_JOB_MEMBERS, MAIN_JOB_SWING_COST

    seen = []

    def stop(*args, recipe=None, **kwargs):
        seen.append(recipe)
        raise KeyboardInterrupt  # nothing trained: only the recipe it was asked for matters here

    monkeypatch.setattr(main_job, "train_generalist", stop)
    with pytest.raises(KeyboardInterrupt):
        main_job.reproduce(tmp_path / "g", cases=["II-1"], episodes=1, progress=False)
    assert [(r.members, r.swing_cost) for r in seen] == [(MAIN_JOB_MEMBERS, MAIN_JOB_SWING_COST)]
    monkeypatch.setattr(main_job, "train", lambda *a, **k: (_ for _ in ()).throw(KeyboardInterrupt()))
    with pytest.raises(KeyboardInterrupt):  # per case: past the recipe's checks, into the first case's training
        main_job.reproduce(tmp_path / "p", per_case=True, cases=["II-1"], episodes=1, progress=False)


def test_reproduce_generalist_keeps_a_validated_snapshot(tmp_path, few_validation_trainees):
    import json

    from dualtrain.reproduce import reproduce
    from rl.reproduce import GeneralistRecipe

    reproduce(tmp_path, cases=["II-1"], episodes=3, runs=2, steps=20, progress=False,  # the CLI's job, shorter,
              recipe=GeneralistRecipe())  # one agent (--members 1)
    data = json.loads((tmp_path / "results.json").read_text())
    sel = data["meta"]["selection"]
    assert data["meta"]["mode"] == "generalist" and data["meta"]["episodes"] == 3
    assert sel["episode"] == 3 and [e["episode"] for e in sel["evaluations"]] == [3]  # only the final policy
    assert 0.0 <= sel["validation_mean_error"] <= sel["validation_worst_error"] <= 1.0
    agent = DDPG.load(tmp_path / "agent_generalist.safetensors")
    assert agent.metadata["selected_episode"] == "3"
    trained = json.loads(agent.metadata["reward"])  # the reward it trained on (the rig's is the built-in's)
    assert (trained["violation_excess"], trained["violation_penalty"]) == ("session", 4.0)
    # the case's row also says what the generalist's reward pays most for (penalty 4 per unit of authority above the
    # session's ω*, Δ in dm: ω* itself), and how far from it
    from rl import reward_optimal_engagement
    from rl.reproduce import GENERALIST_LENGTH_UNIT, GENERALIST_VIOLATION_EXCESS, GENERALIST_VIOLATION_PENALTY
    from rl.reward import RewardConfig

    (row,) = data["cases"]
    own = reward_optimal_engagement("II-1", RewardConfig(violation_penalty=GENERALIST_VIOLATION_PENALTY,
                                                         length_unit=GENERALIST_LENGTH_UNIT,
                                                         violation_excess=GENERALIST_VIOLATION_EXCESS))
    assert row["reward_optimum"] == own and own == pytest.approx(row["omega_star"], abs=1e-9)
    per_window = reward_optimal_engagement("II-1", RewardConfig(violation_penalty=GENERALIST_VIOLATION_PENALTY,
                                                                length_unit=GENERALIST_LENGTH_UNIT,
                                                                violation_excess="authority"))
    assert per_window > row["omega_star"] + 0.01  # II-1's windows spread: a per-window price pays above ω*
    assert row["agent_omega_bias"] == pytest.approx(row["agent_omega_mean"] - row["omega_star"])
    assert row["agent_reward_error"] >= abs(row["agent_omega_mean"] - own) - 1e-12
    assert f"| {own:.3f} |" in (tmp_path / "results.md").read_text()
    with pytest.raises(SystemExit) as e:  # refused by the parser, before anything runs
        main(["reproduce", "--cases", "II-1", "--episodes", "0", "--out", str(tmp_path / "x"), "--no-progress"])
    assert e.value.code == 2 and not (tmp_path / "x").exists()


def test_updates_per_step_takes_that_many_learning_steps_per_window_and_one_is_algorithm_1():
    import pytest

    from rl import EngagementEnv
    from rl.ddpg import DDPGConfig
    from rl.training import train

    counts = {}
    for k in (1, 3):
        env = EngagementEnv(scenario="I-1", episode_windows=12, safety=False)
        cfg = DDPGConfig(hidden=(16,), batch_size=8, learning_starts=8, updates_per_step=k)
        res = train(env, cfg, episodes=2, steps=12, progress=False)
        counts[k] = res.agent.learn_steps
    # 24 windows; the first update once 8 transitions are in: 17 windows learn, k steps each
    assert counts == {1: 17, 3: 51}
    for bad in (0, 65, 2.0, True):
        with pytest.raises(ValueError, match="updates_per_step"):
            DDPGConfig(updates_per_step=bad)


def test_the_recipe_flags_of_reproduce_make_the_recipe():
    from dualtrain.cli import build_parser
    from dualtrain.cli_agent import recipe_from_args
    from rl.reproduce import GeneralistRecipe, generalist_reward

    p = build_parser()
    from rl.reproduce import MAIN_JOB_MEMBERS, MAIN_JOB_SWING_COST, main_job_recipe

    # by default five generalists with a swing cost, deployed as their median; per case the paper's way, one agent each
    assert (MAIN_JOB_MEMBERS, MAIN_JOB_SWING_COST) == (5, 0.5)
    assert main_job_recipe() == GeneralistRecipe(members=5, swing_cost=0.5)
    assert main_job_recipe(True) == GeneralistRecipe()
    assert recipe_from_args(p.parse_args(["reproduce"])) == main_job_recipe()
    assert recipe_from_args(p.parse_args(["reproduce", "--per-case"])) == GeneralistRecipe()
    assert recipe_from_args(p.parse_args(["reproduce", "--members", "1", "--swing-cost", "0"])) == GeneralistRecipe()
    assert recipe_from_args(p.parse_args(["reproduce", "--members", "1"])) == GeneralistRecipe(swing_cost=0.5)
    flags = {a.dest: a for a in p._subparsers._group_actions[0].choices["reproduce"]._actions}
    assert f"default {MAIN_JOB_MEMBERS};" in flags["members"].help  # the parser names them without importing rl
    assert f"default {MAIN_JOB_SWING_COST:g} for the generalists" in flags["swing_cost"].help
    got = recipe_from_args(p.parse_args(["reproduce", "--observation", "forecast", "--train-behind-layers",
                                         "--nonstationary-fraction", "0.25", "--cut-cost", "0.2", "--swing-cost",
                                         "0.3", "--selection", "engagement", "--violation-excess", "authority",
                                         "--violation-penalty", "4", "--members", "3"]))
    assert got == GeneralistRecipe("forecast", True, 0.25, 0.2, 0.3, "engagement", "authority", 4.0, 3)
    from rl.reward import VIOLATION_EXCESS

    excess = next(a for a in p._subparsers._group_actions[0].choices["reproduce"]._actions
                  if a.dest == "violation_excess")
    assert excess.choices == list(VIOLATION_EXCESS)  # the parser names them without importing rl
    reward = generalist_reward(got)
    assert (reward.violation_excess, reward.violation_penalty) == ("authority", 4.0)
    default = generalist_reward(GeneralistRecipe())  # the generalist's: 4 per unit of authority above ω*
    assert (default.violation_excess, default.violation_penalty) == ("session", 4.0)
    paper = generalist_reward(GeneralistRecipe(violation_excess="relative", violation_penalty=2.0))
    assert (paper.violation_excess, paper.violation_penalty) == ("relative", 2.0)
    from rl.reproduce import MAX_TOGETHER
    from shared_control.argtypes import members

    assert members(str(MAX_TOGETHER)) == MAX_TOGETHER  # the parser's bound is the recipe's, named without rl
    for bad in (["--selection", "eta"], ["--nonstationary-fraction", "1.5"], ["--cut-cost", "-1"], ["--members", "0"],
                ["--members", str(MAX_TOGETHER + 1)]):
        with pytest.raises(SystemExit) as e:
            p.parse_args(["reproduce", *bad])
        assert e.value.code == 2
    with pytest.raises(ValueError, match="nonstationary_fraction"):
        GeneralistRecipe(nonstationary_fraction=2.0)
    with pytest.raises(ValueError, match=r"members must be an integer in \[1, 16\]"):
        GeneralistRecipe(members=0)


def test_generalists_trained_together_are_each_the_agent_its_seed_trains_alone(tmp_path, monkeypatch,
                                                                               few_validation_trainees):
    """``GeneralistRecipe.members``: the seeds of member_seeds train in one batched step; each member's weights,
    chosen snapshot and validation errors are those of its seed trained alone, its episodes are logged under its
    seed, and the agent deployed is the median of the members."""
    import csv
    from dataclasses import replace

    import numpy as np

    import rl.reproduce
    from rl.ensemble import MedianEnsemble
    from rl.reproduce import GeneralistRecipe, member_seeds, train_generalist
    from rl.selection import PolicySelector

    class InProcess(PolicySelector):  # the same evaluations and choice as the background worker's (tested there)
        def __init__(self, make, config):
            super().__init__(make(), config)

        def close(self):
            pass

    monkeypatch.setattr(rl.reproduce, "BackgroundSelector", InProcess)  # no interpreter started per selection

    def cfg(seed):
        return DDPGConfig(hidden=(16,), batch_size=8, learning_starts=8, seed=seed)

    assert member_seeds(0, 1) == [0] and member_seeds(1, 3) == [3, 4, 5]
    episodes = 12  # the snapshots of episodes 10 and 12 are evaluated: each member's choice is a real one
    res, sel = train_generalist(cfg(1), episodes, 1, steps=10, progress=False, recipe=GeneralistRecipe(members=2),
                                log_csv=tmp_path / "log.csv")
    assert isinstance(res.agent, MedianEnsemble) and len(res.members) == 2
    compared = 0
    for member, record, seed in zip(res.members, sel["members"], (2, 3)):
        alone, own = train_generalist(cfg(seed), episodes, seed, steps=10, progress=False)
        assert [e["episode"] for e in own["evaluations"]] == [10, 12]
        mine, theirs = member.agent.state_tensors(), alone.agent.state_tensors()  # the kept snapshots
        assert member.agent.learn_steps == alone.agent.learn_steps == episodes * 10 - 7
        for k in theirs:
            assert torch.equal(mine[k], theirs[k]), k
            compared += 1
        assert record["seed"] == seed and {k: record[k] for k in own} == own
        assert [e.episode_return for e in member.episodes] == [e.episode_return for e in alone.episodes]
    assert compared == 2 * 16  # four networks × two layers × weights and biases, per member
    assert sel["episode"] == [r["episode"] for r in sel["members"]]
    assert sel["validation_worst_error"] == max(r["validation_worst_error"] for r in sel["members"])
    rows = list(csv.DictReader(open(tmp_path / "log.csv")))
    assert [(r["seed"], r["episode"]) for r in rows] == [(s, str(e)) for e in range(1, episodes + 1)
                                                         for s in ("2", "3")]
    obs = np.random.default_rng(0).uniform(0, 1, (20, 3)).astype(np.float32)
    for o in obs:
        assert res.agent(o) == pytest.approx(float(np.median([m.agent(o) for m in res.members])))
    # torch's learning step when the config names it (batched products: the same to float rounding)
    slow = DDPGConfig(hidden=(16,), batch_size=8, learning_starts=8, seed=1, fused_step=False)
    both, _ = train_generalist(slow, 2, 1, steps=10, progress=False, recipe=GeneralistRecipe(members=2), select=False)
    alone, _ = train_generalist(replace(slow, seed=2), 2, 2, steps=10, progress=False, select=False)
    mine, theirs = both.members[0].agent.state_tensors(), alone.agent.state_tensors()
    assert alone.agent.learn_steps == 13 and all(torch.allclose(mine[k], theirs[k], atol=1e-6) for k in theirs)


def test_members_with_per_case_is_refused_before_anything_trains(tmp_path, capsys):
    assert main(["reproduce", "--per-case", "--members", "2", "--cases", "I-1", "--out", str(tmp_path / "x"),
                 "--no-progress"]) == 2
    assert "--members apply to the generalist only" in capsys.readouterr().err and not (tmp_path / "x").exists()


def _clear_draw_caches() -> None:
    """The process-wide caches the trainees' draws read (so that threads race on building them)."""
    import shared_control.continuity as continuity
    import shared_control.nonstationary as nonstationary
    import shared_control.scenarios as scenarios

    for f in (scenarios._generate, scenarios._noise_pool, scenarios._task_material, nonstationary._generate,
              continuity.c_contract):
        f.cache_clear()


@pytest.mark.parametrize("fraction", [0.0, 0.5])
def test_resets_on_threads_draw_what_resets_in_turn_draw(fraction):
    """Several seeds' environments reset on the reset pool (its caches cold) give each the trainee, first
    observation and first windows it draws reset alone, in order (caches cold too); one environment gets no pool."""
    from rl.reproduce import generalist_env
    from rl.training import _reset_all, _reset_threads, usable_cores

    seeds = [0, 5, 9, 12]

    def draws(threads: int) -> list:
        _clear_draw_caches()
        envs = [generalist_env(nonstationary_fraction=fraction) for _ in seeds]
        with _reset_threads(threads) as pool:
            assert (pool is None) == (threads == 1 or usable_cores() == 1)
            pairs = _reset_all(envs, seeds, 2, pool)
        steps = [[env.step(np.array([0.7], np.float32))[0] for _ in range(3)] for env in envs]
        return [(o, info, None if env.window_bounds is None else env.window_bounds.copy(), st)
                for (o, info), env, st in zip(pairs, envs, steps)]

    with _reset_threads(len(seeds), 1) as capped:  # a sweep's trial, one core of its own: in turn
        assert capped is None
    alone, threaded = draws(1), draws(len(seeds))
    assert len(threaded) == len(alone) == len(seeds)
    for (o1, i1, b1, s1), (o2, i2, b2, s2) in zip(threaded, alone):
        np.testing.assert_array_equal(o1, o2)
        assert i1.keys() == i2.keys() and all(np.array_equal(i1[k], i2[k]) for k in i1)
        assert (b1 is None) == (b2 is None) and (b1 is None or np.array_equal(b1, b2))
        np.testing.assert_array_equal(np.array(s1), np.array(s2))  # the drawn consoles' first windows
    assert len({np.array(st).tobytes() for *_, st in alone}) == len(seeds)  # four seeds, four trainees
