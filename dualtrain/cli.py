"""``dualtrain``, the command line: one parser for every command, and the exit codes they share.

The commands live beside it in the application: the agent's (:mod:`dualtrain.cli_agent`: ``train``,
``regulate``, ``reproduce``), the checks (:mod:`dualtrain.cli_checks`: ``assess``, ``validate``, ``rig``),
``sweep`` (:mod:`dualtrain.cli_sweep`), the live path's (:mod:`dualtrain.cli_live`: ``serve``, ``station``,
``keygen``), ``report`` (:mod:`dualtrain.report`) and ``bench``.  Each imports what it needs when it runs,
so ``dualtrain --help`` stays fast.

The application is the one place that knows both the agent and the live path: it loads a checkpoint's
policy for ``serve --agent`` and hands it in.  Exit codes: 0 ok, 1 a check failed, 2 bad input (one line,
no traceback), 130 interrupted.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

from shared_control import argtypes

from . import cli_live
from .cli_agent import (
    add_env_args,
    add_observation_arg,
    add_recipe_args,
    cmd_regulate,
    cmd_reproduce,
    cmd_train,
)
from .cli_checks import add_learning_step_arg, cmd_assess, cmd_rig, cmd_validate
from .cli_sweep import add_sweep_parser
from .executor import EngineError, add_engine_args

__all__ = ["build_parser", "main", "load_agent"]

BENCH_DESCRIPTION = ("Run every benchmark in bench/ (estimation, shared control, safety, the real-time core and "
                     "path, the station and server under faults, training) and print the figures, with the peers' "
                     "ratios; --write-docs replaces docs/benchmarks.md with the report, --out FILE writes it "
                     "elsewhere.")


def load_agent(path: str, allow_unverified: bool = False):
    """The numpy policy of a DDPG checkpoint, or of an ensemble's folder (:class:`rl.ensemble.MedianEnsemble`);
    refused, without running code, when corrupt; a format-1 file only with ``allow_unverified``."""
    from rl.training import load_policy

    return load_policy(path, allow_unverified=allow_unverified).numpy_policy()  # a CheckpointError is a ValueError


def _cmd_bench(args: argparse.Namespace) -> int:
    script = Path(__file__).resolve().parent.parent / "bench" / "run_all.py"
    if not script.exists():
        print("dualtrain bench: bench/run_all.py is part of the source tree; run it from a checkout",
              file=sys.stderr)
        return 2
    argv = [sys.executable, str(script)] + (["--quick"] if args.quick else [])
    argv += (["--json", args.json] if args.json else []) + (["--out", args.out] if args.out else [])
    argv += ["--write-docs"] if args.write_docs else []
    return subprocess.run(argv).returncode


def _cmd_report(args: argparse.Namespace) -> int:
    from .report import write_report

    out = Path(args.out)
    refused = argtypes.check_outputs([out], args.force)
    if refused:
        print(f"dualtrain report: {refused}", file=sys.stderr)
        return 2
    path = write_report(args.folders, out, title=args.title)  # a folder with nothing to report: exit 2 (main)
    print(f"wrote {path} ({path.stat().st_size // 1024} KiB, self-contained: open it in any browser, or print it)")
    return 0


def _add_parsers(sub) -> None:
    cli_live.add_parsers(sub, load_agent=load_agent)
    b = sub.add_parser("bench", help="run every benchmark (docs/benchmarks.md only with --write-docs)",
                       description=BENCH_DESCRIPTION)
    for flag, what in (("--quick", "shorter runs (under 3 minutes)"),
                       ("--write-docs", "replace the committed docs/benchmarks.md")):
        b.add_argument(flag, action="store_true", help=what)
    b.add_argument("--json", help="also write the figures as JSON here")
    b.add_argument("--out", help="write the markdown report to this file")
    b.set_defaults(func=_cmd_bench)
    r = sub.add_parser("report", help="one self-contained HTML report of sessions (served, regulated, trained)",
                       description="Write one HTML file for a session or a trainee's series of sessions: skill "
                                   "Φ_Δ, authority and deviation against ε per window (with the filter's "
                                   "interventions), their trend across sessions, the summary numbers and every "
                                   "figure of the folders. Each DIR is what serve --out, regulate, train, "
                                   "validate or reproduce wrote. No external requests; printable.")
    r.add_argument("folders", nargs="+", metavar="DIR", help="output folders, in the order of the sessions")
    r.add_argument("--out", default="report.html", metavar="FILE", help="the report (default report.html)")
    r.add_argument("--title", default=None, help="the report's title")
    r.add_argument("--force", action="store_true", help="replace an existing report")
    r.set_defaults(func=_cmd_report)


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("dualtrain")
    except PackageNotFoundError:  # a source tree that was not installed
        return "unknown (not installed)"


def build_parser() -> argparse.ArgumentParser:
    """The whole command line's parser (for documentation and tests)."""
    parser = argparse.ArgumentParser(
        prog="dualtrain",
        description=(
            "dualtrain: safe, adaptive dual-user shared-control training. An expert and a trainee "
            "drive one robot; an agent sets the trainee's authority, a safety filter bounds it."
        ),
    )
    parser.add_argument("--version", action="version", version=f"dualtrain {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    p = sub.add_parser(
        "assess",
        help="assess a trainee against the expert from a recorded session",
        description=(
            "Assess a recorded session (CSV or NPZ: time, expert xyz, trainee xyz, optional desired xyz). "
            "Prints the paper's skill measures, path-length similarity Φ_ϱ (Eq. 3b), jerk similarity Φ_ν "
            "(Eq. 4b) and skill Φ_Δ = Φ_ϱ·Φ_ν (Eq. 5), plus SPARC and LDLJ smoothness for both operators. "
            "Derivatives come from a constant-jerk Kalman filter and RTS smoother."
        ),
    )
    p.add_argument("file", help="recorded session, .csv or .npz")
    p.add_argument("--units", choices=["m", "cm", "mm"], default=None,
                   help="unit of positions in the file when the file does not declare it (default m)")
    p.add_argument("--rate", type=argtypes.positive, default=None, metavar="HZ",
                   help="resample to this rate before assessing (default: the file's own rate)")
    p.add_argument("--noise", type=argtypes.length, default=1e-5, metavar="LENGTH",
                   help="your console's position noise σ, the Kalman filter's measurement noise, with its unit "
                        "whatever the file's: 10um, 0.01mm, 1e-5m (a bare number is m; default 10um, the Omega.3's "
                        "resolution). A noisier console is smoothed more: the filter's corner is "
                        "bandwidth·(10um/σ)^(1/4), printed")
    p.add_argument("--bandwidth", type=argtypes.positive, default=8.0, metavar="HZ",
                   help="bandwidth of the human motion kept by the filter for a 10um console: the motion's model "
                        "(default 8 Hz)")
    p.add_argument("--columns", metavar="MAP", default=None,
                   help="the file's column names for ours, e.g. t=time,expert_x=ex,... (CSV)")
    p.add_argument("--rig", metavar="FILE", help="a rig profile: its units and rate for the recording")
    p.add_argument("--plot", metavar="PNG", help="write a Fig. 4-style trajectory comparison (3-D and 2-D)")
    p.add_argument("--json", action="store_true",
                   help="print the figures as one JSON line, stdout's last (the text goes to stderr)")
    p.add_argument("--json-file", metavar="FILE", help="also write the figures as JSON to FILE")
    p.add_argument("--force", action="store_true", help="replace existing output files")
    p.set_defaults(func=cmd_assess)

    v = sub.add_parser(
        "validate",
        help="scripted safety validation: scenarios x faults x policies, with and without the safety layers",
        description=(
            "Run the safety validation campaign: each of the paper's scenarios, under each fault of the library "
            "(NaN bursts, dropped samples, a stale console, timestamp jumps, a lunge towards the workspace edge, "
            "tremor x10, a skill collapse, a deviation burst at the screened rate, an error level changing 10x "
            "between windows, an expert pause), with each authority policy (always-maximum, random, "
            "constant, and a trained agent if given), once with the predictive filter and budget guard and once "
            "without. Writes DIR/validation.json, validation.md and validation.png. Cells run in parallel "
            "processes; results are deterministic by seed."
        ),
    )
    v.add_argument("--quick", action="store_true", help="30 s per cell instead of 200 s (every fault and policy)")
    v.add_argument("--scenarios", metavar="LIST", help="comma-separated cases, e.g. I-1,II-2 (default all seven)")
    v.add_argument("--faults", metavar="LIST", help="comma-separated faults (default all)")
    v.add_argument("--policies", metavar="LIST", help="comma-separated policies (default all built-in)")
    v.add_argument("--agent", metavar="CKPT", help="a trained agent checkpoint to validate as the 'agent' policy")
    v.add_argument("--allow-unverified", action="store_true",
                   help="read a format-1 checkpoint, which carries no SHA-256 of its tensors (only if you trust it)")
    v.add_argument("--recordings", metavar="PATH", help="your own recorded session, or a folder of them, as cases "
                                                        "(each cell lasts the recording; needs ε)")
    v.add_argument("--rig", metavar="FILE", help="a rig profile: rate, units, window, ε and workspace for "
                                                 "--recordings; recorded in validation.json")
    v.add_argument("--rmse-limit", type=argtypes.positive, default=None, metavar="CM", help="ε in cm for --recordings "
                                                                                    "(default: the rig's)")
    v.add_argument("--units", choices=["m", "cm", "mm"], default=None,
                   help="units of recordings without a '# units:' line")
    v.add_argument("--columns", metavar="MAP", default=None, help="the recordings' column names, e.g. t=time,...")
    v.add_argument("--workspace", type=argtypes.workspace, default=None, metavar="M",
                   help="the consoles' workspace box, half-widths in m (default: the rig's, else ±0.12 m)")
    v.add_argument("--json", action="store_true", help="print the summary as one JSON line instead")
    v.add_argument("--out", default="out/validation", metavar="DIR", help="output folder (default out/validation)")
    v.add_argument("--seed", type=argtypes.count, default=0, help="campaign seed (default 0)")
    add_engine_args(v)
    v.add_argument("--force", action="store_true", help="replace existing report files")
    v.add_argument("--no-progress", action="store_true", help="no progress bar")
    v.set_defaults(func=cmd_validate)

    t = sub.add_parser(
        "train", help="train a DDPG agent (Algorithm 1) on one case or a distribution of trainees",
        description=("Train the engagement agent with DDPG at the paper's Table I settings (learning rates 1e-4, "
                     "400-node networks, γ = 0.99, batch 256, τ = 0.001 every 3 steps, OU exploration), one decision "
                     "per 1 s window, episodes of 200 decisions from a random initial authority. Writes "
                     "DIR/agent.safetensors, training.csv (per-episode return, mean decision, violations, "
                     "interventions) and training.png."),
    )
    add_env_args(t, "out/agent")
    t.add_argument("--episodes", type=argtypes.positive_count, default=200, help="episodes (default 200, the paper's)")
    t.add_argument("--steps", type=argtypes.positive_count, default=None, help="decisions per episode (default 200)")
    t.add_argument("--safety", action=argparse.BooleanOptionalAction, default=False,
                   help="train behind the watchdog, filter and guard (default --no-safety, the paper's Algorithm 1: "
                        "the reward's violation penalty teaches the limit; regulate, validate and serve run behind "
                        "them); recorded in summary.json")
    add_observation_arg(t)
    add_learning_step_arg(t)
    t.add_argument("--device", default="cpu", help="torch device (default cpu; cuda where available)")
    t.add_argument("--bf16", action="store_true", help="bfloat16 autocast for the networks")
    t.add_argument("--updates-per-step", type=int, choices=range(1, 65), default=1, metavar="K",
                   help="learning steps per decision window (1, Algorithm 1's; more learn more per simulated window)")
    t.add_argument("--tensorboard", metavar="DIR", help="also log to TensorBoard in DIR")
    t.add_argument("--json", action="store_true", help="also print the summary (summary.json) as one JSON line")
    t.set_defaults(func=cmd_train)

    r = sub.add_parser(
        "regulate", help="regulate a trainee's engagement with a trained agent (Algorithm 2)",
        description=("Load a trained actor and regulate the trainee's authority for T decisions from random initial "
                     "authorities (or a given one), behind the safety filter and guard. Prints the converged "
                     "decision against the analytic optimum ω*; writes DIR/regulation.csv and regulation.png."),
    )
    r.add_argument("checkpoint", help="agent checkpoint (.safetensors) from `dualtrain train` or `reproduce`, or an "
                                      "ensemble's folder (rl.ensemble: the median of its members' proposals)")
    r.add_argument("--allow-unverified", action="store_true",
                   help="read a format-1 checkpoint, which carries no SHA-256 of its tensors (only if you trust it)")
    add_env_args(r, "out/regulate")
    r.add_argument("--runs", type=argtypes.positive_count, default=10, help="runs from random initial ω (default 10)")
    r.add_argument("--steps", type=argtypes.positive_count, default=200, help="decisions per run (default 200)")
    r.add_argument("--initial-omega", type=argtypes.unit_interval, default=None,
                   help="start every run from this ω instead")
    r.add_argument("--safety", action=argparse.BooleanOptionalAction, default=True,
                   help="regulate behind the watchdog, filter and guard (default; --no-safety: without them); "
                        "recorded in summary.json")
    r.add_argument("--feedback", choices=["decision", "applied"], default="decision",
                   help="what the agent observes after a layer cut its decision: the ω and Δ the decision would "
                        "have made (default), or the ones the layers applied; recorded in summary.json")
    r.add_argument("--json", action="store_true", help="also print the summary (summary.json) as one JSON line")
    r.set_defaults(func=cmd_regulate)

    rp = sub.add_parser(
        "reproduce", help="the main job: the paper's seven cases, their table and figures",
        description=("Reproduce the paper's seven cases: train five generalist agents together over a "
                     "distribution of trainees (each keeping the training snapshot that does best on 14 held-out "
                     "validation trainees drawn from the same distribution) and deploy the median of their "
                     "proposals (--members 1: one agent), "
                     "or, with --per-case, one agent per case for 200 episodes x 200 steps; regulate every case "
                     "from 10 random initial authorities, and write DIR/results.json, results.md, the checkpoints "
                     "and figures like the paper's Figs. 4-18 (training curves, decisions from random starts, "
                     "deviation with and without the agent, trajectories)."),
    )
    rp.add_argument("--quick", action="store_true", help="shorter training that still converges")
    rp.add_argument("--per-case", action="store_true", help="train one agent per case, as the paper did")
    rp.add_argument("--cases", metavar="LIST", help="comma-separated cases, e.g. I-1,II-2 (default all seven)")
    rp.add_argument("--out", default="results", metavar="DIR", help="output folder (default results)")
    rp.add_argument("--seed", type=argtypes.count, default=0, help="seed (default 0)")
    rp.add_argument("--episodes", type=argtypes.positive_count, default=None, metavar="N",
                    help="training episodes (default: 300 for the generalist, 200 per case; 80 and 60 with --quick)")
    rp.add_argument("--seeds", type=argtypes.positive_count, default=None, metavar="N",
                    help="also run the main job's training for runs 0 … N−1 (run s: the --members generalists of "
                         "seeds K·s … K·s + K − 1, none shared between runs) and write the across-seeds table "
                         "(DIR/across_seeds/, a sweep on --engine)")
    add_recipe_args(rp)
    add_learning_step_arg(rp)
    add_engine_args(rp)
    rp.add_argument("--force", action="store_true", help="replace existing results")
    rp.add_argument("--no-progress", action="store_true", help="no progress bars")
    rp.add_argument("--json", action="store_true",
                    help="print a summary as one JSON line, stdout's last (the tables go to stderr)")
    rp.set_defaults(func=cmd_reproduce)

    rg = sub.add_parser("rig", help="write or check a rig profile (rig.toml), which --rig FILE reads",
                        description="A rig profile says how your rig samples, measures and limits: the consoles' "
                                    "rate, the recordings' units, the decision window, the slave, ε, the rate and "
                                    "continuity limits, the workspace box and the reward. 'rig init FILE' writes a "
                                    "commented one with the built-in values; 'rig show FILE' checks one and prints "
                                    "what it resolves to (JSON).")
    rg.add_argument("action", choices=["init", "show"], help="init: write a template; show: check and print")
    rg.add_argument("file", help="the profile (e.g. rig.toml)")
    rg.add_argument("--force", action="store_true", help="init: replace an existing file")
    rg.set_defaults(func=cmd_rig)
    add_sweep_parser(sub)
    _add_parsers(sub)
    return parser



def _mark_partial(paths, since: float) -> list[str]:
    """Rename each of a command's outputs (files, or every file under a folder) written since ``since`` to
    NAME.partial.EXT (never over another file), so that an interrupted run's files are not taken for a finished
    run's and do not block the next run."""
    kept, files = [], []
    for p in map(Path, paths):  # a folder: every file written under it
        files += sorted(q for q in p.rglob("*") if q.is_file() and ".partial" not in q.name) if p.is_dir() else [p]
    for p in files:
        try:
            if not p.is_file() or p.stat().st_mtime < since - 1.0:
                continue
        except OSError:
            continue
        stem, k = p.stem + ".partial", 1
        target = p.with_name(stem + p.suffix)
        while target.exists():
            k += 1
            target = p.with_name(f"{stem}{k}{p.suffix}")
        p.rename(target)
        kept.append(str(target))
    return kept


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``dualtrain`` console script: parse, run the command, map failures to exit codes."""
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra:  # the command's own usage and error, not the top level's
        subs = next((a.choices for a in parser._actions if isinstance(a, argparse._SubParsersAction)), {})
        (subs.get(getattr(args, "command", None)) or parser).error(f"unrecognized arguments: {' '.join(extra)}")
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    started = time.time()
    try:
        return int(args.func(args))
    except KeyboardInterrupt:  # Ctrl-C: one line, what was written so far kept apart as partial, exit 130
        kept = _mark_partial(getattr(args, "partial_outputs", []), started)
        print(f"dualtrain {args.command}: interrupted" + (f"; partial outputs kept as {', '.join(kept)}" if kept
                                                          else ""), file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader went away (`dualtrain assess f.csv | head`): stop quietly
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except (ValueError, OSError, EngineError) as exc:  # bad input (a value, a missing or unreadable file, an
        print(f"dualtrain {args.command}: {exc}", file=sys.stderr)  # engine out of reach): exit 2, no traceback
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
