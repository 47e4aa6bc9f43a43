"""``dualtrain sweep`` on the command line, and the across-seeds table that ``reproduce --seeds N`` adds."""

from __future__ import annotations

import argparse
import shutil
import sys
from dataclasses import asdict
from pathlib import Path

from shared_control import argtypes

from .cli_checks import add_learning_step_arg
from .executor import add_engine_args, engine_from_args

__all__ = ["add_sweep_parser", "cmd_sweep", "across_seeds"]

SWEEP_DESCRIPTION = (
    "Sweep seeds and settings: every trial trains one generalist over the trainee distribution with its "
    "settings (the main job deploys the median of five: `reproduce --seeds N` measures that policy), keeps its "
    "validated snapshot, regulates each case from random starts behind the safety layers "
    "and scores it (the largest |ω − ω*| over the cases, violations). Trials are the seeds × the product of "
    "every --grid (or --samples random picks from it). Writes DIR/sweep.md (each setting across seeds, then "
    "every trial), sweep.csv, sweep.json and sweep.png. On --engine local (default) a finished trial's record "
    "is kept in DIR/trials/; on --engine ray the trials are Ray Tune trials (DIR/tune/). Either way --resume "
    "runs what an interrupted sweep left undone.")


def _outputs(out: Path) -> list[Path]:
    return argtypes.outputs("sweep", out)


def _start(out: Path, resume: bool, force: bool) -> str | None:
    """Why the sweep cannot start in ``out`` (None when it can); ``force`` clears an earlier sweep's records."""
    earlier = [p for p in (out / "trials", out / "tune") if p.exists()]
    if resume:
        return None if earlier else f"nothing to resume in {out} (no trials/ or tune/ there)"
    refused = argtypes.check_outputs(_outputs(out), force)
    if refused:
        return refused
    if earlier and not force:
        return f"{earlier[0]} holds an earlier sweep's trials; pass --resume to continue it or --force to start again"
    for p in earlier:
        shutil.rmtree(p)
    return None


def across_seeds(out: Path, seeds: int, cases: list[str], episodes: int, runs: int, steps: int, engine,
                 progress: bool, recipe=None, learning_step: str = "compiled") -> dict[str, Path]:
    """``reproduce --seeds N``: the generalist of seeds 0 … N−1, trained by ``recipe`` (default the paper's way),
    scored on ``cases`` (``out/across_seeds/``)."""
    from rl.reproduce import GeneralistRecipe

    from .sweep import SweepConfig, run_sweep, trials_of, write_tables

    cfg = SweepConfig(cases=tuple(cases), episodes=episodes, runs=runs, regulate_steps=steps,
                      recipe=recipe or GeneralistRecipe(), learning_step=learning_step)
    where = out / "across_seeds"
    records = run_sweep(trials_of(list(range(seeds)), {}, cfg), where, engine, resume=True, progress=progress)
    from .reproduce import recipe_text

    how = "" if cfg.recipe in (None, GeneralistRecipe()) else f"; trained {recipe_text(asdict(cfg.recipe))}"
    paths = write_tables(records, where, title=f"Across seeds (the generalist, {episodes} episodes{how})")
    if any(r.get("heldout_cuts") is not None for r in records):  # the engagement targets, per seed
        from .heldout import baseline_figures, targets_table

        lines = targets_table(records, baseline_figures(steps))
        with open(paths["md"], "a") as fh:
            fh.write("\n" + "\n".join(lines) + "\n")
    return paths


def cmd_sweep(args: argparse.Namespace) -> int:
    """``sweep``: run the trials on the engine and write the tables and figure."""
    from shared_control.scenarios import SCENARIOS

    from .cli_checks import names
    from .sweep import SweepConfig, parse_grid, parse_seeds, run_sweep, trials_of, write_tables

    out = Path(args.out)
    seeds, grid = parse_seeds(args.seeds), parse_grid(args.grid)
    cases = names(args.cases, list(SCENARIOS), "case") or list(SCENARIOS)
    why = _start(out, args.resume, args.force)
    if why:
        print(f"dualtrain sweep: {why}", file=sys.stderr)
        return 2
    corpus = args.trainee != "distribution"
    if corpus and not Path(args.trainee).is_dir():
        raise ValueError(f"--trainee must be 'distribution' or a folder of recordings, got {args.trainee!r}")
    if corpus and args.rmse_limit is None:
        raise ValueError("--trainee FOLDER needs ε: --rmse-limit CM")
    cfg = SweepConfig(cases=tuple(cases), episodes=args.episodes, steps=args.steps, runs=args.runs,
                      regulate_steps=args.regulate_steps, select=args.select, trainee=args.trainee,
                      rmse_limit=None if args.rmse_limit is None else args.rmse_limit / 100.0,
                      holdout=args.holdout, units=args.units, learning_step=args.learning_step)
    trials = trials_of(seeds, grid, cfg, samples=args.samples, sample_seed=args.sample_seed)
    engine = engine_from_args(args)
    records = run_sweep(trials, out, engine, resume=args.resume, max_failures=args.max_failures,
                        progress=not args.no_progress)
    paths = write_tables(records, out)
    best = min(records, key=lambda r: r["worst_error"])
    summary = {"command": "sweep", "trials": len(records), "engine": engine.engine, "seeds": seeds, "grid": grid,
               "best": {"key": best["key"], "worst_error": best["worst_error"]},
               "violations": sum(r["violations"] for r in records), "files": [str(p) for p in paths.values()]}
    if args.json:
        print(argtypes.summary_json(summary))
    else:
        print(paths["md"].read_text())
        print(f"best: {best['key']} (worst |ω − ω*| {best['worst_error']:.3f}); wrote "
              + ", ".join(str(p) for p in paths.values()))
    return 0


def add_sweep_parser(sub) -> None:
    """Add ``sweep`` to the command line."""
    from .sweep import SWEEP_PARAMS

    s = sub.add_parser("sweep", help="seeds × settings on the local engine or Ray Tune, a table and a figure",
                       description=SWEEP_DESCRIPTION,
                       epilog="--grid names: " + "; ".join(f"{k} ({v[1]})" for k, v in SWEEP_PARAMS.items()))
    s.add_argument("--seeds", default="0", metavar="LIST", help="seeds: 0-9, 0,3,5 or 0-2,7 (default 0)")
    s.add_argument("--grid", action="append", metavar="NAME=V1,V2", help="a setting's values (repeatable)")
    s.add_argument("--samples", type=argtypes.positive_count, default=None, metavar="N",
                   help="random search: N random picks from the --grid lists instead of their product")
    s.add_argument("--sample-seed", type=argtypes.count, default=0, help="the random search's seed (default 0)")
    s.add_argument("--cases", metavar="LIST", help="the cases each trial is scored on (default all seven)")
    s.add_argument("--trainee", default="distribution", metavar="FOLDER",
                   help="distribution (the generalist, default) or a folder of recordings: train on all but the "
                        "held-out share, score on the held-out recordings against their own ω*")
    s.add_argument("--rmse-limit", type=argtypes.positive, default=None, metavar="CM",
                   help="ε in cm for --trainee FOLDER")
    s.add_argument("--holdout", type=argtypes.unit_interval, default=0.2, metavar="F",
                   help="--trainee FOLDER: the share held out for scoring (default 0.2)")
    s.add_argument("--units", choices=["m", "cm", "mm"], default=None,
                   help="units of recordings without a '# units:' line")
    s.add_argument("--episodes", type=argtypes.positive_count, default=300, help="training episodes (default 300)")
    s.add_argument("--steps", type=argtypes.positive_count, default=None,
                   help="decisions per training episode (200)")
    s.add_argument("--runs", type=argtypes.positive_count, default=10,
                   help="regulation runs per case (default 10)")
    s.add_argument("--regulate-steps", type=argtypes.positive_count, default=200,
                   help="decisions per run (default 200)")
    add_learning_step_arg(s)
    s.add_argument("--select", action=argparse.BooleanOptionalAction, default=True,
                   help="deploy the snapshot best on the validation trainees (default; --no-select: the last)")
    add_engine_args(s)
    s.add_argument("--resume", action="store_true", help="continue an interrupted sweep in --out")
    s.add_argument("--max-failures", type=argtypes.count, default=2, help="ray: retries of a failed trial (default 2)")
    s.add_argument("--out", default="out/sweep", metavar="DIR", help="output folder (default out/sweep)")
    s.add_argument("--force", action="store_true", help="replace an earlier sweep's tables and trials")
    s.add_argument("--json", action="store_true", help="print the summary as one JSON line instead of the table")
    s.add_argument("--no-progress", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_sweep)
