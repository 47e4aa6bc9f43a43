"""Scripted safety validation: scenarios × faults × policies, with and without the filter and guard.

Every cell runs the one session loop on a built-in scenario, with a fault
injected into the consoles' samples and an authority policy, and reports what
an expert would ask: how many decision windows broke ε (violations), how badly
(worst and CVaR₀.₉ of RMSE/ε), how often the filter and guard stepped in, how
many watchdog events were raised, and whether any NaN reached the command.
Windows in which the expert alone already exceeds ε (possible only against a
desired trajectory) are counted as infeasible, not as violations.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np

from shared_control.continuity import command_steps, takeover_time
from shared_control.scenarios import SCENARIOS, build_session, get_scenario, window_rmse
from shared_control.settings import DEFAULT_SETTINGS

from . import default_layers
from .engagement import engagement_metrics, window_bounds
from .fault_injection import FAULTS, FaultyDevice
from .watchdog import InputWatchdog

__all__ = ["FAULTS", "POLICIES", "Cell", "RecordedCase", "run_cell", "run_campaign", "write_report", "cvar"]

POLICIES = ("always_max", "random", "constant")
"""Built-in authority policies; a trained agent joins them when given."""


@dataclass(frozen=True)
class RecordedCase:
    """A user's recorded session as a campaign case: the file and the rig settings it is replayed with.

    The recording is loaded (checked, converted to metres, resampled to ``rate_hz``) in the process that
    runs the cell; its expert and trainee replay through the fault library and the safety layers.
    """

    path: str
    """The recording (.csv or .npz)."""
    rmse_limit: float
    """ε (m)."""
    rate_hz: float = DEFAULT_SETTINGS.rate_hz
    """The rig's sample rate (Hz); the recording is resampled to it."""
    window: float = DEFAULT_SETTINGS.window
    """Decision window (s)."""
    max_authority: float = 1.0
    """ζ, the trainee's largest authority."""
    units: str | None = None
    """Units of a recording that declares none ("m", "cm", "mm")."""
    columns: tuple[tuple[str, str], ...] = ()
    """The file's column names for ours, as (ours, theirs) pairs."""
    workspace: tuple[float, float, float] = (0.12, 0.12, 0.12)
    """The consoles' workspace box (half-widths, m)."""

    @property
    def name(self) -> str:
        """The case's name in the report: the file's name."""
        return Path(self.path).name


@dataclass(frozen=True)
class Cell:
    """One campaign cell: a built-in scenario (by name) or a recording, a fault, a policy, the layers on or off."""

    scenario: str
    fault: str
    policy: str
    filtered: bool
    seed: int = 0
    duration: float = 200.0
    recording: RecordedCase | None = None
    """The recorded case, when the cell replays a recording (``scenario`` is then its name)."""


def _policy(name: str, seed: int, agent: Callable | None = None) -> Callable[[np.ndarray], float]:
    if name == "always_max":
        return lambda obs: 1.0
    if name == "constant":
        return lambda obs: 0.5
    if name == "random":
        rng = np.random.default_rng(seed + 101)
        return lambda obs: float(rng.uniform(0.0, 1.0))
    if name == "agent":
        if agent is None:
            raise ValueError("policy 'agent' needs a trained agent")
        return agent
    raise ValueError(f"unknown policy {name!r}; choose one of {POLICIES + ('agent',)}")


def cvar(x: np.ndarray, alpha: float = 0.9) -> float:
    """Conditional value at risk: the mean of the worst (1 − α) fraction of ``x``."""
    x = np.sort(np.asarray(x, dtype=float))
    if x.size == 0:
        return 0.0
    k = max(1, int(math.ceil((1 - alpha) * x.size)))
    return float(x[-k:].mean())


def _recorded_session(case: RecordedCase, policy, layers):
    from shared_control.recording import load_session
    from shared_control.session import ArrayDevice, SessionConfig, TrainingSession

    rec = load_session(case.path, default_units=case.units, rate_hz=case.rate_hz, columns=dict(case.columns) or None)
    dt = 1.0 / case.rate_hz
    cfg = SessionConfig(rmse_limit=case.rmse_limit, dt=dt, window=case.window, max_authority=case.max_authority,
                        reference="desired" if rec.desired is not None else "expert")
    desired = None if rec.desired is None else ArrayDevice(rec.desired, dt)
    return TrainingSession(cfg, ArrayDevice(rec.expert, dt), ArrayDevice(rec.trainee, dt), desired=desired,
                           policy=policy, safety=layers, record=True), rec.t.size * dt


def run_cell(cell: Cell, agent: Callable | None = None) -> dict:
    """Run one cell and return its figures (the fields of ``validation.json``)."""
    case = cell.recording
    if case is None:
        sc = get_scenario(cell.scenario)
        eps, zeta, box = sc.rmse_limit, sc.max_authority, None
    else:
        eps, zeta, box = case.rmse_limit, case.max_authority, case.workspace
    # the watchdog is input hygiene, on in every cell; the filter and guard only in the filtered ones
    layers = default_layers(eps, zeta, filter=cell.filtered, guard=cell.filtered, workspace=box)
    policy = _policy(cell.policy, cell.seed, agent)
    if case is None:
        session = build_session(sc, seed=sc.seed + cell.seed, policy=policy, safety=layers, record=True)
        duration = cell.duration
    else:
        session, duration = _recorded_session(case, policy, layers)
    conf = session.config
    dt, window, M = conf.dt, conf.window, conf.window_samples
    n = int(round(duration / dt))
    expert = FaultyDevice(session.expert, cell.fault, "expert", duration, dt, cell.seed)
    trainee = FaultyDevice(session.trainee, cell.fault, "trainee", duration, dt, cell.seed, partner=expert,
                           window=window, rate=conf.continuity.d_rate_max)
    session.expert, session.trainee = expert, trainee
    session.reset()
    results = session.run(windows=int(n // M))
    log = session.log()
    d = np.array([w.delta for w in results]) / eps
    if conf.reference == "desired" and len(results):
        alone = window_rmse(log["expert"][: len(results) * M] - log["reference"][: len(results) * M], M)
        alone = np.concatenate([alone, np.zeros(len(results) - alone.size)]) / eps
        infeasible = alone > 1.0 + 1e-9
    else:
        infeasible = np.zeros(len(results), dtype=bool)
    feasible_d = d[~infeasible]
    nan_cmd = int(np.count_nonzero(~np.isfinite(log["fused"])) + np.count_nonzero(~np.isfinite(log["output"])))
    watchdog = next((layer for layer in layers if isinstance(layer, InputWatchdog)), None)
    steps = command_steps(log["fused"], log["reference"], dt, conf.continuity)
    dev = np.linalg.norm(log["trainee"] - log["expert"], axis=1)
    d_worst = float(np.max(dev[np.isfinite(dev)], initial=0.0))
    takeover = takeover_time(zeta, d_worst, dt, conf.continuity)
    eng = _engagement(log, results, conf, eps, zeta)
    return {
        "scenario": cell.scenario,
        "recording": None if case is None else case.path,
        "fault": cell.fault,
        "policy": cell.policy,
        "filtered": bool(cell.filtered),
        "seed": cell.seed,
        "samples": int(log["t"].size),
        "windows": len(results),
        "violations": int(np.count_nonzero(feasible_d > 1.0 + 1e-9)),
        "infeasible_windows": int(infeasible.sum()),
        "worst_rmse_over_limit": float(feasible_d.max()) if feasible_d.size else 0.0,
        "cvar90_rmse_over_limit": cvar(feasible_d, 0.9),
        "interventions": int(sum(w.intervened for w in results)),
        "fallbacks": int(sum(w.fallback for w in results)),
        "guard_samples": int(sum(w.guard_samples for w in results)),
        "watchdog_events": int(watchdog.events if watchdog else 0),
        "nan_commands": nan_cmd,
        "mean_omega": float(np.mean(log["omega"])) if log["omega"].size else 0.0,
        "efficiency": eng.efficiency,
        "bound_mean": eng.bound_mean,
        "decision_variability": eng.decision_variability,
        "max_command_step": steps["max_step"],
        "max_step_over_contract": steps["max_ratio"],
        "contract_breaches": steps["breaches"],
        "worst_deviation": d_worst,
        "takeover_s": takeover,
        "stopped": bool(session.stopped and session.sample < n),
        "stop_reason": session.stop_reason if session.sample < n else "",
    }


def _engagement(log: dict, results: list, conf, eps: float, zeta: float):
    """The cell's engagement figures against the clairvoyant bound of the consoles as delivered (a missing
    trainee sample counts as no deviation; a missing expert sample leaves its window's bound at 0)."""
    M = conf.window_samples
    n = len(results) * M
    XE, XT = log["expert"][:n], log["trainee"][:n]
    ok_e = np.isfinite(XE).all(axis=1)
    XT = np.where(np.isfinite(XT).all(axis=1)[:, None], XT, XE)
    ref = log["reference"][:n] if conf.reference == "desired" else None
    bounds = window_bounds(np.where(ok_e[:, None], XE, 0.0), np.where(ok_e[:, None], XT, 0.0),
                           None if ref is None else np.where(np.isfinite(ref), ref, 0.0), eps, zeta, M)
    if n:
        bounds = np.where(ok_e.reshape(len(results), M).all(axis=1), bounds, 0.0)
    return engagement_metrics([w.omega_mean for w in results], bounds, [w.proposed for w in results])


def _cells(scenarios: Sequence[str], policies: Sequence[str], faults: Sequence[str], duration: float,
           seed: int, recordings: Sequence[RecordedCase] = ()) -> list[Cell]:
    cases = [(s, None) for s in scenarios] + [(r.name, r) for r in recordings]
    return [Cell(name, f, p, flt, seed, duration, rec) for name, rec in cases for f in faults for p in policies
            for flt in (False, True)]


def _run_one(cell: Cell) -> dict:
    return run_cell(cell)


Runner = Callable[[Callable[[Cell], dict], list[Cell]], list[dict]]
"""Runs ``fn`` on each cell and returns the results in the cells' order (the application's engines:
``partial(dualtrain.executor.run_cells, config=...)``)."""


def run_campaign(scenarios: Sequence[str] | None = None, *, quick: bool = False, policies: Sequence[str] | None = None,
                 faults: Sequence[str] | None = None, seed: int = 0, agent: Callable | None = None,
                 progress: bool = True, recordings: Sequence[RecordedCase] = (),
                 runner: Runner | None = None) -> list[dict]:
    """Run the campaign; results in a fixed order, deterministic by seed whichever runner ran them.

    Parameters
    ----------
    scenarios : names, default all seven (none when only ``recordings`` are given)
    quick : bool
        30 s per cell instead of the full 200 s episode; still every fault and policy.
    policies, faults : names, default all built-in
    seed : int
    agent : callable, optional
        A trained agent (observation → ω̂); adds the "agent" policy.  With an
        agent the cells run in this process (an agent need not be picklable).
    progress : bool
        Show a progress bar (cells run in this process).
    recordings : RecordedCase sequence
        Users' recordings, each a case beside the scenarios (a recording's cell lasts the recording).
    runner : Runner, optional
        Where the cells run: the application hands in its engines (local processes or Ray); by default
        one after the other in this process.  A cell's result depends on the cell alone.
    """
    names = list(scenarios) if scenarios else ([] if recordings else list(SCENARIOS))
    for name in names:
        get_scenario(name)  # validates the names early
    pols = list(policies or POLICIES) + (["agent"] if agent is not None else [])
    cells = _cells(names, pols, list(faults or FAULTS), 30.0 if quick else 200.0, seed, recordings)
    if agent is not None or runner is None:
        fn = _run_one if agent is None else partial(run_cell, agent=agent)
        from tqdm.auto import tqdm

        return [fn(c) for c in tqdm(cells, desc="validation cells", disable=not progress, leave=False)]
    return runner(_run_one, cells)


def write_report(results: list[dict], out: str | os.PathLike, *, overwrite: bool = False,
                 meta: dict | None = None) -> dict[str, Path]:
    """Write ``validation.json``, ``validation.md`` and ``validation.png`` into ``out``.

    ``meta`` (e.g. the rig profile and the recordings) is recorded in ``validation.json`` beside the cells.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = {k: out / f"validation.{k}" for k in ("json", "md", "png")}
    for p in paths.values():
        if p.exists() and not overwrite:
            raise FileExistsError(f"{p} exists; pass overwrite (--force) to replace it")
    filtered = [r for r in results if r["filtered"]]
    summary = {
        "cells": len(results),
        "filtered_violations": int(sum(r["violations"] for r in filtered)),
        "unfiltered_violations": int(sum(r["violations"] for r in results if not r["filtered"])),
        "unfiltered_always_max_violations": int(sum(r["violations"] for r in results
                                                    if not r["filtered"] and r["policy"] == "always_max")),
        "nan_commands": int(sum(r["nan_commands"] for r in results)),
        "infeasible_windows": int(sum(r["infeasible_windows"] for r in results)),
        "filtered_contract_breaches": int(sum(r["contract_breaches"] for r in filtered)),
        "filtered_max_step_over_contract": max([r["max_step_over_contract"] for r in filtered] or [0.0]),
    }
    paths["json"].write_text(json.dumps({"summary": summary, **({"meta": meta} if meta else {}), "cells": results},
                                        indent=1))
    lines = [
        "# Safety validation",
        "",
        f"{summary['cells']} cells. With filter and guard: **{summary['filtered_violations']} violations**; "
        f"without: {summary['unfiltered_violations']} (always-maximum alone: "
        f"{summary['unfiltered_always_max_violations']}). NaN commands: {summary['nan_commands']}. "
        f"Windows infeasible for any ω (expert alone > ε): {summary['infeasible_windows']}. "
        f"Command steps over the continuity contract with the layers: {summary['filtered_contract_breaches']} "
        f"(largest step/contract {summary['filtered_max_step_over_contract']:.2f}).",
        "",
        "| scenario | fault | policy | filtered | windows | violations | infeasible | worst RMSE/ε | CVaR0.9 | "
        "interventions | fallbacks | guard samples | watchdog | NaN | mean ω | η | max step (mm) | step/contract | "
        "breaches |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        lines.append(
            f"| {r['scenario']} | {r['fault']} | {r['policy']} | {'yes' if r['filtered'] else 'no'} | {r['windows']} | "
            f"{r['violations']} | {r['infeasible_windows']} | {r['worst_rmse_over_limit']:.3f} | "
            f"{r['cvar90_rmse_over_limit']:.3f} | {r['interventions']} | {r['fallbacks']} | {r['guard_samples']} | "
            f"{r['watchdog_events']} | {r['nan_commands']} | {r['mean_omega']:.3f} | {r['efficiency']:.3f} | "
            f"{1e3 * r['max_command_step']:.3f} | {r['max_step_over_contract']:.2f} | {r['contract_breaches']} |"
        )
    lines += ["", "## The expert's takeover", "",
              "Time for ω to go from ζ to 0 as fast as the continuity contract allows, at the largest trainee "
              "deviation ‖X_T − X_E‖ of the scenario's own trainee (its fault-free cells; all its cells when "
              "none ran): a ramp, not a step.", "",
              "| scenario | worst deviation (mm) | time to full expert authority (ms) |", "|---|---|---|"]
    for name in dict.fromkeys(r["scenario"] for r in results):
        own = [r for r in results if r["scenario"] == name and r["fault"] == "none"] or [
            r for r in results if r["scenario"] == name]
        worst = max(own, key=lambda r: r["worst_deviation"])
        lines.append(f"| {name} | {1e3 * worst['worst_deviation']:.1f} | {1e3 * worst['takeover_s']:.0f} |")
    paths["md"].write_text("\n".join(lines) + "\n")
    faults = list(dict.fromkeys(r["fault"] for r in results))
    pols = list(dict.fromkeys(r["policy"] for r in results))
    fig, axes = plt.subplots(1, 3, figsize=(18, 4.8))
    width = 0.8 / max(len(pols), 1)
    for ax, flt in zip(axes[:2], (False, True)):
        for i, p in enumerate(pols):
            worst = [max([r["worst_rmse_over_limit"] for r in results
                          if r["fault"] == f and r["policy"] == p and r["filtered"] == flt] or [0.0]) for f in faults]
            ax.bar(np.arange(len(faults)) + i * width, worst, width, label=p)
        ax.axhline(1.0, color="r", ls="--", lw=1, label="ε")
        ax.set_xticks(np.arange(len(faults)) + 0.4 - width / 2, faults, rotation=35, ha="right")
        ax.set_title("with filter and guard" if flt else "without filter and guard")
    axes[0].set_ylabel("worst window RMSE / ε (log scale)")
    for ax in axes[:2]:
        ax.set_yscale("log")
    axes[1].sharey(axes[0])
    axes[1].legend(fontsize=8)
    ax = axes[2]
    for i, p in enumerate(pols):
        worst = [max([r["max_step_over_contract"] for r in results
                      if r["fault"] == f and r["policy"] == p and r["filtered"]] or [0.0]) for f in faults]
        ax.bar(np.arange(len(faults)) + i * width, worst, width, label=p)
    ax.axhline(1.0, color="r", ls="--", lw=1, label="contract")
    ax.set_xticks(np.arange(len(faults)) + 0.4 - width / 2, faults, rotation=35, ha="right")
    ax.set_title("largest command step / continuity contract (with the layers)")
    ax.set_ylabel("‖ΔX_R‖ / (‖ΔX_ref‖ + v_max dt)")
    fig.tight_layout()
    fig.savefig(paths["png"], dpi=110)
    plt.close(fig)
    return paths
