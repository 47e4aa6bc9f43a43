"""``dualtrain sweep``: seeds × settings, each trial a whole generalist (train, select, regulate, score).

A trial trains the generalist over the trainee distribution with its settings, keeps the validated
snapshot, regulates each case from random starts behind the layers and scores it as ``results.json``
does (the largest |ω − ω*| over the cases, violations).  The trials of a sweep are the product of the
seeds and every ``--grid NAME=V1,V2`` (or, with ``samples``, that many random picks from those lists).

Two engines run them: ``local`` (processes on this machine; a finished trial's record in
``DIR/trials/`` is kept, so ``resume`` runs only the trials without one) and ``ray`` (Ray Tune: one
trial per Tune trial, ``FailureConfig(max_failures)`` retries a failed one, ``Tuner.restore`` resumes
an interrupted sweep).  A trial's result depends on its settings alone (its seed included), whichever
engine ran it.  The table (``sweep.md``, ``sweep.csv``, ``sweep.json``) and figure (``sweep.png``) list
every trial and, per setting, its results across seeds.
"""

from __future__ import annotations

import csv
import itertools
import json
import os
import textwrap
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from shared_control.argtypes import summary_json

__all__ = ["SWEEP_PARAMS", "SweepConfig", "Trial", "parse_seeds", "parse_grid", "trials_of", "run_trial",
           "run_sweep", "write_tables", "RECORD_KEYS"]

SWEEP_PARAMS = {
    "episodes": (int, "training episodes"),
    "steps": (int, "decisions per training episode"),
    "penalty": (float, "the reward's violation penalty per unit of excess over ε"),
    "reward_unit": (float, "Δ's length unit in the reward, Eq. (8) (m)"),
    "ou_sigma": (float, "OU exploration σ"),
    "noise_decay": (float, "the exploration's decay per episode"),
    "reward_scale": (float, "the scale of rewards for learning"),
    "actor_lr": (float, "the actor's learning rate"),
    "critic_lr": (float, "the critic's learning rate"),
}
"""What a sweep can vary besides the seed: name → (type, meaning)."""

_DDPG_FIELDS = {"ou_sigma": "ou_sigma", "noise_decay": "noise_decay", "reward_scale": "reward_scale",
                "actor_lr": "actor_lr", "critic_lr": "critic_lr"}


@dataclass(frozen=True)
class SweepConfig:
    """What every trial of a sweep shares (a trial's own settings override ``episodes`` and ``steps``)."""

    cases: tuple[str, ...] = ("I-1", "I-2", "II-1", "II-2", "II-3", "III-1", "III-2")
    """The cases each trial is scored on."""
    episodes: int = 300
    """Training episodes (the generalist's default)."""
    steps: int | None = None
    """Decisions per training episode (None: the environment's 200)."""
    runs: int = 10
    """Regulation runs per case, from random initial authorities."""
    regulate_steps: int = 200
    """Decisions per regulation run."""
    select: bool = True
    """Deploy the snapshot that did best on the validation trainees (False: the last one)."""
    trainee: str = "distribution"
    """``distribution`` (the generalist), or a folder of recordings: train on all but the held-out share and
    score on the held-out ones (each against its own ω*) instead of the cases."""
    rmse_limit: float | None = None
    """ε (m) for a folder of recordings."""
    holdout: float = 0.2
    """The share of a folder's recordings held out for scoring (the last by name)."""
    units: str | None = None
    """Units of recordings that declare none."""
    heldout: bool = True
    """Also score each trial's agent on the held-out non-stationary trainees (``dualtrain.heldout``; about 15 s)."""
    recipe: object = None
    """How each trial's generalist is trained and selected (an ``rl.reproduce.GeneralistRecipe``; None: the paper's
    way). Not imported here: the sweep's parser stays free of torch."""
    learning_step: str = "compiled"
    """The learning step: ``compiled`` (``rl.fused``, where the networks have one hidden layer) or ``torch``."""


@dataclass(frozen=True)
class Trial:
    """One trial: its seed, its settings (sorted (name, value) pairs) and the sweep's shared config."""

    seed: int
    params: tuple[tuple[str, float | int], ...] = ()
    config: SweepConfig = field(default_factory=SweepConfig)

    @property
    def key(self) -> str:
        """A name for the trial that its settings alone make (the file of its record)."""
        parts = [f"seed={self.seed}"] + [f"{k}={v:g}" for k, v in self.params]
        return ",".join(parts)


def _ints(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        part = part.strip()
        a, sep, b = part.partition("-")
        if not (a.isdigit() and (not sep or b.isdigit())):
            raise ValueError(f"--seeds: {part!r} is not a seed (N) or a range (A-B) of non-negative integers")
        lo, hi = int(a), int(b) if sep else int(a)
        if hi < lo or hi - lo > 10_000:
            raise ValueError(f"--seeds: the range {part!r} must run upwards and hold at most 10 001 seeds")
        out += range(lo, hi + 1)
    return out


def parse_seeds(text: str) -> list[int]:
    """``"0-9"``, ``"0,3,5"`` or ``"0-2,7"`` → the seeds (each once, in order)."""
    return list(dict.fromkeys(_ints(text)))


def parse_grid(items: list[str] | None) -> dict[str, list]:
    """``["penalty=1,2,3", "episodes=200,300"]`` → ``{"penalty": [1.0, 2.0, 3.0], "episodes": [200, 300]}``.

    Names are those of :data:`SWEEP_PARAMS`; values must be finite and positive.
    """
    grid: dict[str, list] = {}
    for item in items or []:
        name, sep, values = item.partition("=")
        name = name.strip()
        if not sep or name not in SWEEP_PARAMS:
            raise ValueError(f"--grid {item!r}: write NAME=V1,V2,... with NAME one of {', '.join(SWEEP_PARAMS)}")
        if name in grid:
            raise ValueError(f"--grid {name} is given twice")
        kind = SWEEP_PARAMS[name][0]
        try:
            vals = [kind(v.strip()) for v in values.split(",") if v.strip()]
        except ValueError:
            raise ValueError(f"--grid {name}: every value must be {'an integer' if kind is int else 'a number'}, "
                             f"got {values!r}") from None
        if not vals or not all(np.isfinite(v) and v > 0 for v in vals):
            raise ValueError(f"--grid {name}: give one or more finite values > 0, got {values!r}")
        grid[name] = list(dict.fromkeys(vals))
    return grid


def trials_of(seeds: list[int], grid: dict[str, list], config: SweepConfig, samples: int | None = None,
              sample_seed: int = 0) -> list[Trial]:
    """The sweep's trials: every seed × the grid's product, or × ``samples`` random picks from it (seeded)."""
    names = sorted(grid)
    combos = [tuple(zip(names, vals)) for vals in itertools.product(*(grid[n] for n in names))]
    if samples is not None:
        rng = np.random.default_rng(sample_seed)
        combos = [tuple((n, grid[n][int(rng.integers(len(grid[n])))]) for n in names) for _ in range(samples)]
    return [Trial(s, c, config) for c in combos for s in seeds]


def run_trial(trial: Trial) -> dict:
    """Train, select, regulate and score one trial; its record (settings, scores, time)."""
    import torch

    from rl.ddpg import DDPGConfig
    from rl.reproduce import TRAINING_CONFIG, GeneralistRecipe, generalist_reward, score_case, train_generalist

    torch.set_num_threads(1)  # one core per trial; the same arithmetic in every worker
    p = dict(trial.params)
    cfg = trial.config
    ddpg = DDPGConfig(**{**asdict(TRAINING_CONFIG), "seed": trial.seed, "fused_step": cfg.learning_step == "compiled",
                         **{f: p[k] for k, f in _DDPG_FIELDS.items() if k in p}})
    env_kwargs = {k: v for k, v in (("violation_penalty", p.get("penalty")),
                                    ("reward_length_unit", p.get("reward_unit"))) if v is not None}
    episodes = int(p.get("episodes", cfg.episodes))
    steps = p.get("steps", cfg.steps)
    t0 = time.perf_counter()
    if cfg.trainee != "distribution":
        if cfg.recipe not in (None, GeneralistRecipe()):
            raise ValueError("a sweep over a folder of recordings trains the paper's way: its recipe applies to the "
                             "generalist only")
        return _corpus_trial(trial, ddpg, episodes, steps, env_kwargs, t0)
    res, selection = train_generalist(ddpg, episodes, trial.seed, steps=None if steps is None else int(steps),
                                      progress=False, env_kwargs=env_kwargs, select=cfg.select, recipe=cfg.recipe,
                                      reset_threads=1)  # one core per trial: its resets in turn
    reward = generalist_reward(cfg.recipe, env_kwargs)
    rows = [score_case(res.agent, case, cfg.runs, cfg.regulate_steps, trial.seed, baselines=False, reward=reward)[0]
            for case in cfg.cases]
    errors = {r["case"]: r["agent_omega_error"] for r in rows}
    found = {"biases": {r["case"]: r["agent_omega_bias"] for r in rows},
             "reward_errors": {r["case"]: r["agent_reward_error"] for r in rows}}
    held = None
    if cfg.heldout:  # the agent alone on the held-out non-stationary trainees (their baselines do not change)
        from .heldout import score_nonstationary, summarize

        rows_h = score_nonstationary(res.agent, steps=cfg.regulate_steps, baselines=())[0]
        held = summarize(rows_h)["agent"]
        held["cuts"] = sum(r["policies"]["agent"]["guard_samples"] + r["policies"]["agent"]["filter_samples"]
                           for r in rows_h)
    return _record(trial, episodes, errors, sum(r["violations"] for r in rows), selection["episode"],
                   selection["validation_worst_error"], t0, held, **found)


RECORD_KEYS = ("key", "seed", "params", "episodes", "worst_error", "mean_error", "worst_case", "errors", "violations",
               "selected_episode", "validation_worst_error", "heldout_efficiency", "heldout_worst_efficiency",
               "heldout_violations", "heldout_cuts", "heldout_variability", "biases", "reward_errors", "seconds")
"""The fields of a trial's record (what Tune's metrics carry back)."""


def _record(trial: Trial, episodes: int, errors: dict[str, float], violations: int, selected: int,
            validation_worst: float | None, t0: float, held: dict | None = None, biases: dict | None = None,
            reward_errors: dict | None = None) -> dict:
    """A trial's record from its per-case (or per-recording) errors: the fields of :data:`RECORD_KEYS`.

    ``held``: the agent's summary on the held-out non-stationary trainees (:func:`dualtrain.heldout.summarize`);
    ``biases``: each case's mean decision less its ω* (signed); ``reward_errors``: each case's largest distance of
    the decisions from the constant the training reward pays most for (:func:`rl.optimum.reward_optimum`).
    """
    held = held or {}
    rec = {"key": trial.key, "seed": trial.seed, "params": dict(trial.params), "episodes": episodes,
           "worst_error": max(errors.values()), "mean_error": float(np.mean(list(errors.values()))),
           "worst_case": max(errors, key=errors.get), "errors": errors, "violations": int(violations),
           "selected_episode": selected, "validation_worst_error": validation_worst,
           "heldout_efficiency": held.get("efficiency_mean"), "heldout_worst_efficiency": held.get("efficiency_min"),
           "heldout_violations": held.get("violations"), "heldout_cuts": held.get("cuts"),
           "heldout_variability": held.get("decision_variability"), "biases": biases, "reward_errors": reward_errors,
           "seconds": round(time.perf_counter() - t0, 2)}
    assert tuple(rec) == RECORD_KEYS
    return rec


def _corpus_trial(trial: Trial, ddpg, episodes: int, steps, env_kwargs: dict, t0: float) -> dict:
    """A trial on a folder of recordings: train on the training share, score each held-out recording."""
    from rl.env import EngagementEnv
    from rl.training import regulate, train
    from shared_control.recording import recording_files

    cfg = trial.config
    common = dict(trainee=cfg.trainee, rmse_limit=cfg.rmse_limit, units=cfg.units, holdout=cfg.holdout)
    env = EngagementEnv(**common, safety=False, **env_kwargs)
    res = train(env, ddpg, episodes=episodes, steps=None if steps is None else int(steps), seed=trial.seed,
                progress=False)
    errors, biases, violations = {}, {}, 0
    for path in recording_files(cfg.trainee, cfg.holdout, "holdout"):  # the held-out share, by name
        held = EngagementEnv(trainee=str(path), rmse_limit=cfg.rmse_limit, units=cfg.units, safety=True)
        traces = [regulate(res.agent, held, cfg.regulate_steps, seed=trial.seed + 1000 * r) for r in range(cfg.runs)]
        errors[path.name] = float(max(abs(t.converged - held.omega_star) for t in traces))
        biases[path.name] = float(np.mean([t.converged for t in traces]) - held.omega_star)
        violations += sum(t.violations for t in traces)
    return _record(trial, episodes, errors, violations, episodes, None, t0, biases=biases)


def _record_path(out: Path, trial: Trial) -> Path:
    return out / "trials" / (trial.key.replace("=", "_").replace(",", "__") + ".json")


def _local_sweep(trials: list[Trial], out: Path, engine, resume: bool, progress: bool) -> list[dict]:
    from dualtrain.executor import run_cells

    (out / "trials").mkdir(parents=True, exist_ok=True)
    done = {}
    for t in trials:
        rec = _record_path(out, t)
        if resume and rec.is_file():
            done[t.key] = json.loads(rec.read_text())
    todo = [t for t in trials if t.key not in done]

    def keep(i: int, result: dict) -> None:  # each trial's record as it finishes: an interruption loses none
        tmp = _record_path(out, todo[i]).with_suffix(".part")
        tmp.write_text(summary_json(result, indent=1))
        os.replace(tmp, _record_path(out, todo[i]))

    # one trial per task unless asked otherwise: a trial takes minutes, so batching saves nothing, and a batch's
    # records would only come back (and be kept) when its last trial ends
    engine = replace(engine, batch=engine.batch or 1)
    fresh = run_cells(run_trial, todo, engine, progress=progress, desc="sweep trials", on_result=keep)
    done.update({t.key: r for t, r in zip(todo, fresh)})
    return [done[t.key] for t in trials]


def _tune_trainable(config: dict, trials: dict | None = None) -> None:
    from ray import tune

    tune.report(run_trial(trials[config["trial"]]))


def _ray_sweep(trials: list[Trial], out: Path, engine, resume: bool, max_failures: int) -> list[dict]:
    try:
        import ray
        from ray import tune
    except ImportError:
        from dualtrain.executor import EngineError

        raise EngineError("--engine ray needs Ray Tune: pip install -e .[cluster]") from None
    by_key = {t.key: t for t in trials}
    trainable = tune.with_resources(tune.with_parameters(_tune_trainable, trials=by_key), {"cpu": 1})
    storage, name = str((out / "tune").resolve()), "sweep"
    started = not ray.is_initialized()
    if started:
        ray.init(address=engine.address, num_cpus=None if engine.address else engine.n_workers,
                 include_dashboard=False, log_to_driver=False, configure_logging=False)
    try:
        path = os.path.join(storage, name)
        if resume and tune.Tuner.can_restore(path):
            tuner = tune.Tuner.restore(path, trainable, resume_errored=True)
        else:
            tuner = tune.Tuner(trainable, param_space={"trial": tune.grid_search(list(by_key))},
                               tune_config=tune.TuneConfig(max_concurrent_trials=engine.n_workers),
                               run_config=tune.RunConfig(name=name, storage_path=storage, verbose=0,
                                                         failure_config=tune.FailureConfig(max_failures=max_failures)))
        grid = tuner.fit()
        got = {}
        for r in grid:
            if r.error is None and r.metrics and "key" in r.metrics:
                got[r.metrics["key"]] = {k: r.metrics[k] for k in RECORD_KEYS if k in r.metrics}
    finally:
        if started:
            ray.shutdown()
    failed = [k for k in by_key if k not in got]
    if failed:
        from dualtrain.executor import EngineError

        raise EngineError(f"{len(failed)} trial(s) failed after {max_failures} retries: {', '.join(failed)}; "
                          "rerun with --resume")
    return [got[t.key] for t in trials]


def run_sweep(trials: list[Trial], out: str | os.PathLike, engine=None, *, resume: bool = False,
              max_failures: int = 2, progress: bool = True) -> list[dict]:
    """Run the trials on the engine (local by default) and return their records in the trials' order.

    Parameters
    ----------
    trials : list of Trial
    out : path-like
        The sweep's folder: ``trials/`` (local) or ``tune/`` (ray) hold what a resume needs.
    engine : EngineConfig, optional
    resume : bool
        Run only what an earlier, interrupted run of the same sweep left undone.
    max_failures : int
        Ray: how many times a failed trial is retried (the local engine retries a dead worker's trials).
    progress : bool
    """
    from dualtrain.executor import EngineConfig

    engine = engine or EngineConfig()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if engine.engine == "ray":
        return _ray_sweep(trials, out, engine, resume, max_failures)
    return _local_sweep(trials, out, engine, resume, progress)


def _episodes(selected) -> str:
    """The kept snapshot's episode, or an ensemble's members' ("300/290/130")."""
    return "/".join(map(str, selected)) if isinstance(selected, (list, tuple)) else str(selected)


def _num(x, digits: int) -> str:
    """A figure with ``digits`` decimals, or "" when it was not measured."""
    return "" if x is None else f"{x:.{digits}f}"


def write_tables(records: list[dict], out: str | os.PathLike, title: str = "Sweep") -> dict[str, Path]:
    """``sweep.md`` (every trial, then each setting across seeds), ``sweep.csv``, ``sweep.json``, ``sweep.png``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    names = sorted({k for r in records for k in r["params"]})
    paths = {ext: out / f"sweep.{ext}" for ext in ("md", "csv", "json", "png")}
    cols = ["seed", *names, "worst_error", "worst_case", "mean_error", "violations", "selected_episode",
            "heldout_efficiency", "seconds"]
    with open(paths["csv"], "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for r in records:
            w.writerow([r["seed"], *(r["params"].get(n, "") for n in names), f"{r['worst_error']:.6f}",
                        r["worst_case"], f"{r['mean_error']:.6f}", r["violations"], _episodes(r["selected_episode"]),
                        _num(r.get("heldout_efficiency"), 6), r["seconds"]])
    paths["json"].write_text(summary_json({"trials": records}, indent=1))
    settings = list(dict.fromkeys(tuple(r["params"].get(n) for n in names) for r in records))
    seeds = list(dict.fromkeys(r["seed"] for r in records))
    label = {s: ", ".join(f"{n}={v:g}" for n, v in zip(names, s)) or "defaults" for s in settings}
    lines = [f"# {title}", "", f"{len(records)} trials: {len(settings)} setting(s) × {len(seeds)} seed(s). "
             "Worst max |ω − ω*| over the cases "
             f"({', '.join(records[0]['errors']) if records else ''}), each from its validated snapshot; "
             f"violations with the layers: {sum(r['violations'] for r in records)}.", "",
             "| setting | " + " | ".join(f"seed {s}" for s in seeds) + " | mean | worst |",
             "|---|" + "---|" * (len(seeds) + 2)]
    for s in settings:
        by_seed = {r["seed"]: r["worst_error"] for r in records if tuple(r["params"].get(n) for n in names) == s}
        vals = list(by_seed.values())
        lines.append(f"| {label[s]} | " + " | ".join(f"{by_seed[x]:.3f}" if x in by_seed else "—" for x in seeds)
                     + f" | {np.mean(vals):.3f} | {max(vals):.3f} |")
    if any(r.get("heldout_efficiency") is not None for r in records):
        lines += ["", "Engagement efficiency η of each setting's agent on the held-out non-stationary trainees "
                  "(mean over the trainees; the baselines on the same trainees are the same for every trial):", "",
                  "| setting | " + " | ".join(f"seed {s}" for s in seeds) + " | mean | worst |",
                  "|---|" + "---|" * (len(seeds) + 2)]
        for s in settings:
            by_seed = {r["seed"]: r["heldout_efficiency"] for r in records
                       if tuple(r["params"].get(n) for n in names) == s and r.get("heldout_efficiency") is not None}
            vals = list(by_seed.values()) or [float("nan")]
            lines.append(f"| {label[s]} | " + " | ".join(f"{by_seed[x]:.3f}" if x in by_seed else "—" for x in seeds)
                         + f" | {np.mean(vals):.3f} | {min(vals):.3f} |")
    if any(r.get("biases") for r in records):
        lines += ["", "Where the errors come from: the mean over the cases of each agent's signed error (its mean "
                  "decision less ω*), and its worst distance from the constant its training reward pays most for "
                  "(`rl.optimum.reward_optimum`, above ω* where a trainee's windows spread; a trainee drawn from "
                  "recordings has none):", "",
                  "| setting | measure | " + " | ".join(f"seed {s}" for s in seeds) + " | mean |",
                  "|---|---|" + "---|" * (len(seeds) + 1)]
        measures = (("mean signed ω − ω*", "biases", lambda v: float(np.mean(list(v.values()))), "+.3f"),
                    ("worst abs(ω − the reward's optimum)", "reward_errors", lambda v: max(v.values()), ".3f"))
        for s in settings:
            for what, key, of, fmt in measures:
                vals = {r["seed"]: of(r[key]) for r in records
                        if tuple(r["params"].get(n) for n in names) == s and r.get(key)}
                if vals:  # (records of an older version, or of recordings, lack the measure)
                    lines.append(f"| {label[s]} | {what} | " + " | ".join(format(vals[x], fmt) if x in vals else "—"
                                                                         for x in seeds)
                                 + f" | {format(float(np.mean(list(vals.values()))), fmt)} |")
    lines += ["", "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in records:
        lines.append(f"| {r['seed']} | " + "".join(f"{r['params'].get(n, '')} | " for n in names)
                     + f"{r['worst_error']:.3f} | {r['worst_case']} | {r['mean_error']:.3f} | {r['violations']} | "
                       f"{_episodes(r['selected_episode'])} | {_num(r.get('heldout_efficiency'), 3) or '—'} | "
                       f"{r['seconds']:.0f} |")
    paths["md"].write_text("\n".join(lines) + "\n")
    fig, ax = plt.subplots(figsize=(max(6.5, 1.2 * len(settings) + 2), 4))
    for i, s in enumerate(settings):
        vals = [r["worst_error"] for r in records if tuple(r["params"].get(n) for n in names) == s]
        ax.scatter(np.full(len(vals), i) + np.linspace(-0.15, 0.15, len(vals)), vals, s=18, zorder=3)
        ax.hlines(np.mean(vals), i - 0.3, i + 0.3, color="k", lw=1.5)
    ax.set_xticks(range(len(settings)), [label[s] for s in settings], rotation=20, ha="right")
    ax.set_ylabel("worst max |ω − ω*| over the cases")
    width = fig.get_size_inches()[0]  # a long recipe's title wrapped to the figure (11 characters an inch)
    ax.set_title(textwrap.fill(title, int(width * 11)) + "\neach dot a seed, the bar their mean", fontsize=10)
    fig.tight_layout()
    fig.savefig(paths["png"], dpi=110)
    plt.close(fig)
    return paths
