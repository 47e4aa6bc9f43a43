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
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from shared_control.continuity import command_steps, takeover_time
from shared_control.scenarios import SCENARIOS, build_session, get_scenario, window_rmse

from . import default_layers
from .watchdog import InputWatchdog

__all__ = ["FAULTS", "POLICIES", "Cell", "run_cell", "run_campaign", "write_report", "cvar"]

FAULTS = ("none", "nan_burst", "dropped_samples", "stale_console", "timestamp_jump", "lunge", "tremor_x10",
          "skill_collapse", "deviation_burst", "error_10x_windows", "expert_pause")
"""The fault library (applied to the trainee's console unless the name says expert)."""

POLICIES = ("always_max", "random", "constant")
"""Built-in authority policies; a trained agent joins them when given."""


@dataclass(frozen=True)
class Cell:
    """One campaign cell."""

    scenario: str
    fault: str
    policy: str
    filtered: bool
    seed: int = 0
    duration: float = 200.0


class _FaultyDevice:
    """Wraps a console and rewrites its samples for one fault (deterministic by seed)."""

    def __init__(self, inner, fault: str, role: str, duration: float, dt: float, seed: int,
                 partner=None, window: float = 2.0, rate: float = 0.05) -> None:
        self.inner, self.fault, self.role, self.dt = inner, fault, role, dt
        self.window, self.rate = window, rate
        self.duration = duration
        self.partner = partner
        self.rng_seed = seed
        self.reset()

    def reset(self) -> None:
        self.inner.reset()
        self.i = 0
        self.rng = np.random.default_rng(self.rng_seed)
        self.frozen = None
        self.pause_x = None
        self.resume_offset = None
        self.burst_u = None

    def observe(self, omega) -> None:
        obs = getattr(self.inner, "observe", None)
        if obs is not None:
            obs(omega)

    def read(self, n: int):
        t, x = self.inner.read(n)
        t = np.array(t, dtype=float)
        x = np.array(x, dtype=float)
        k = self.i + np.arange(t.shape[0])
        self.i += t.shape[0]
        T = self.duration
        f = self.fault
        ts = k * self.dt
        if self.role == "trainee":
            if f == "nan_burst":
                bad = ((ts % 20.0) >= 7.0) & ((ts % 20.0) < 7.05)  # 50 ms of NaN every 20 s
                x[bad] = np.nan
            elif f == "dropped_samples":
                x[self.rng.random(t.shape[0]) < 0.05] = np.nan  # 5 % of samples lost
            elif f == "stale_console":
                for j in range(t.shape[0]):  # the console freezes for 0.3 s every 15 s
                    if (ts[j] % 15.0) >= 5.0 and (ts[j] % 15.0) < 5.3:
                        if self.frozen is None:
                            self.frozen = (t[j - 1] if j else t[j], x[j - 1] if j else x[j])
                        t[j], x[j] = self.frozen
                    else:
                        self.frozen = None
            elif f == "timestamp_jump":
                t = t + np.where(ts >= 0.4 * T, 0.2, 0.0)  # the clock jumps 0.2 s ahead once
            elif f == "lunge":
                phase = (ts % 25.0) - 10.0  # every 25 s, a 0.6 s lunge towards the workspace edge
                m = (phase >= 0) & (phase < 0.6)
                s = np.sin(np.pi * np.clip(phase / 0.6, 0, 1)) ** 2
                x[m] += s[m, None] * np.array([0.16, 0.0, -0.05])
            elif f == "tremor_x10":
                x += 10 * 2e-4 * np.sin(2 * np.pi * 10.0 * ts)[:, None] * np.array([1.0, 0.7, 0.4])
            elif f == "skill_collapse" and self.partner is not None:
                late = ts >= 0.5 * T
                if late.any():
                    xe = self.partner._last_clean[: t.shape[0]]
                    x[late] = xe[late] + 3.0 * (x[late] - xe[late])  # deviations triple mid-episode
            elif f == "deviation_burst" and self.partner is not None:
                # every 20 s the trainee leaves the expert at the screen's largest rate for 0.3 s, then comes back
                xe = self.partner._last_clean[: t.shape[0]]
                phase = (ts % 20.0) - 12.0
                for j in range(t.shape[0]):
                    if 0.0 <= phase[j] < 0.6:
                        if self.burst_u is None:
                            d0 = x[j] - xe[j]
                            self.burst_u = d0 / max(float(np.linalg.norm(d0)), 1e-12)
                        x[j] = x[j] + self.burst_u * self.rate * min(phase[j], 0.6 - phase[j])
                    else:
                        self.burst_u = None
            elif f == "error_10x_windows" and self.partner is not None:
                # the error level alternates between ×0.316 and ×3.16 of the trainee's own, window by window
                # (a 10× change), moving to the new level over the window's first 0.5 s
                xe = self.partner._last_clean[: t.shape[0]]
                w = np.floor(ts / self.window)
                into = ts - w * self.window
                lo, hi = np.log(10 ** -0.5), np.log(10 ** 0.5)
                now = np.where(w % 2 == 0, lo, hi)
                before = np.where(w == 0, now, np.where(w % 2 == 0, hi, lo))
                blend = np.sin(0.5 * np.pi * np.clip(into / 0.5, 0.0, 1.0)) ** 2
                x = xe + np.exp(before + (now - before) * blend)[:, None] * (x - xe)
        else:
            self._last_clean = x.copy()
            if f == "expert_pause":
                # the expert holds still for 3 s, then takes 1 s to rejoin the motion (a hand does not teleport)
                phase = ts % 40.0
                for j in range(t.shape[0]):
                    if 20.0 <= phase[j] < 23.0:
                        if self.pause_x is None:
                            self.pause_x = x[j].copy()
                        x[j] = self.pause_x
                    elif 23.0 <= phase[j] < 24.0 and self.pause_x is not None:
                        if self.resume_offset is None:
                            self.resume_offset = self.pause_x - x[j]
                        x[j] = x[j] + self.resume_offset * np.cos(0.5 * np.pi * (phase[j] - 23.0)) ** 2
                    else:
                        self.pause_x = self.resume_offset = None
        return t, x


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


def run_cell(cell: Cell, agent: Callable | None = None) -> dict:
    """Run one cell and return its figures (the fields of ``validation.json``)."""
    sc = get_scenario(cell.scenario)
    layers = default_layers(sc.rmse_limit, sc.max_authority, filter=cell.filtered, guard=cell.filtered)
    if not cell.filtered:
        layers = [InputWatchdog()]  # the watchdog is input hygiene, on in every cell
    session = build_session(sc, seed=sc.seed + cell.seed, policy=_policy(cell.policy, cell.seed, agent),
                            safety=layers, record=True)
    n = int(round(cell.duration / sc.dt))
    expert = _FaultyDevice(session.expert, cell.fault, "expert", cell.duration, sc.dt, cell.seed)
    trainee = _FaultyDevice(session.trainee, cell.fault, "trainee", cell.duration, sc.dt, cell.seed, partner=expert,
                            window=sc.window, rate=session.config.continuity.d_rate_max)
    session.expert, session.trainee = expert, trainee
    session.reset()
    results = session.run(windows=int(round(cell.duration / sc.window)))
    log = session.log()
    M = sc.window_samples
    d = np.array([w.delta for w in results]) / sc.rmse_limit
    if sc.reference == "desired" and len(results):
        alone = window_rmse(log["expert"][: len(results) * M] - log["reference"][: len(results) * M], M)
        alone = np.concatenate([alone, np.zeros(len(results) - alone.size)]) / sc.rmse_limit
        infeasible = alone > 1.0 + 1e-9
    else:
        infeasible = np.zeros(len(results), dtype=bool)
    feasible_d = d[~infeasible]
    nan_cmd = int(np.count_nonzero(~np.isfinite(log["fused"])) + np.count_nonzero(~np.isfinite(log["output"])))
    watchdog = next((layer for layer in layers if isinstance(layer, InputWatchdog)), None)
    steps = command_steps(log["fused"], log["reference"], sc.dt, session.config.continuity)
    dev = np.linalg.norm(log["trainee"] - log["expert"], axis=1)
    d_worst = float(np.max(dev[np.isfinite(dev)], initial=0.0))
    takeover = takeover_time(sc.max_authority, d_worst, sc.dt, session.config.continuity)
    return {
        "scenario": cell.scenario,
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
        "max_command_step": steps["max_step"],
        "max_step_over_contract": steps["max_ratio"],
        "contract_breaches": steps["breaches"],
        "worst_deviation": d_worst,
        "takeover_s": takeover,
        "stopped": bool(session.stopped and session.sample < n),
        "stop_reason": session.stop_reason if session.sample < n else "",
    }


def _cells(scenarios: Sequence[str], policies: Sequence[str], faults: Sequence[str], duration: float,
           seed: int) -> list[Cell]:
    return [Cell(s, f, p, flt, seed, duration) for s in scenarios for f in faults for p in policies
            for flt in (False, True)]


def _warm(names: Sequence[str]) -> None:
    for name in names:
        get_scenario(name).generate()


def _run_many(args: tuple[list[Cell], Callable | None]) -> list[dict]:
    cells, agent = args
    return [run_cell(c, agent) for c in cells]


def run_campaign(scenarios: Sequence[str] | None = None, *, quick: bool = False, policies: Sequence[str] | None = None,
                 faults: Sequence[str] | None = None, seed: int = 0, workers: int | None = None,
                 agent: Callable | None = None, progress: bool = True) -> list[dict]:
    """Run the campaign; cells in parallel processes, results in a fixed order (deterministic by seed).

    Parameters
    ----------
    scenarios : names, default all seven
    quick : bool
        30 s per cell instead of the full 200 s episode; still every fault and policy.
    policies, faults : names, default all built-in
    seed : int
    workers : int, optional
        Processes (default: the machine's cores).
    agent : callable, optional
        A trained agent (observation → ω̂); adds the "agent" policy.  With an
        agent the cells run in this process (an agent need not be picklable).
    progress : bool
        Show a progress bar.
    """
    from tqdm.auto import tqdm

    names = list(scenarios or SCENARIOS)
    for name in names:
        get_scenario(name)  # validates the names early
    pols = list(policies or POLICIES) + (["agent"] if agent is not None else [])
    cells = _cells(names, pols, list(faults or FAULTS), 30.0 if quick else 200.0, seed)
    workers = workers or min(os.cpu_count() or 1, 8)
    bar = tqdm(total=len(cells), desc="validation cells", disable=not progress, unit="cell")
    results: list[dict] = []
    if agent is not None or workers <= 1:
        for c in cells:
            results.append(run_cell(c, agent))
            bar.update(1)
    else:
        by_scenario = {name: [c for c in cells if c.scenario == name] for name in names}
        chunks = []
        for name in names:  # chunks share a scenario so each process generates few scenarios
            cs = by_scenario[name]
            size = max(1, math.ceil(len(cs) / max(1, workers)))
            chunks += [cs[i : i + size] for i in range(0, len(cs), size)]
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = [pool.submit(_run_many, (chunk, None)) for chunk in chunks]
            out = {}
            for chunk, fut in zip(chunks, futures):
                res = fut.result()
                for c, r in zip(chunk, res):
                    out[c] = r
                bar.update(len(chunk))
        results = [out[c] for c in cells]
    bar.close()
    return results


def write_report(results: list[dict], out: str | os.PathLike, *, overwrite: bool = False) -> dict[str, Path]:
    """Write ``validation.json``, ``validation.md`` and ``validation.png`` into ``out``."""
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
    paths["json"].write_text(json.dumps({"summary": summary, "cells": results}, indent=1))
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
        "interventions | fallbacks | guard samples | watchdog | NaN | mean ω | max step (mm) | step/contract | "
        "breaches |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        lines.append(
            f"| {r['scenario']} | {r['fault']} | {r['policy']} | {'yes' if r['filtered'] else 'no'} | {r['windows']} | "
            f"{r['violations']} | {r['infeasible_windows']} | {r['worst_rmse_over_limit']:.3f} | "
            f"{r['cvar90_rmse_over_limit']:.3f} | {r['interventions']} | {r['fallbacks']} | {r['guard_samples']} | "
            f"{r['watchdog_events']} | {r['nan_commands']} | {r['mean_omega']:.3f} | "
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
