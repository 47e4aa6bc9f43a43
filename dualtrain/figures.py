"""Figures of the agent's learning and regulation, in the style of the paper's Figs. 5, 7, 9, 12, 14–18."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from shared_control import SCENARIOS

__all__ = ["plot_training", "plot_regulation", "plot_deviation", "plot_against_bound"]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_training(path: str | os.PathLike, episodes, title: str = "", omega_star: float | None = None,
                  selected: int | None = None) -> Path:
    """Accumulated reward per episode (a) and the mean decision per episode (b), as in Figs. 5, 7, 9, 12, 14.

    ``selected`` marks the episode whose snapshot was kept (:class:`rl.selection.PolicySelector`).
    """
    plt = _plt()
    ep = np.array([e.episode for e in episodes])
    ret = np.array([e.episode_return for e in episodes])
    dec = np.array([e.mean_decision for e in episodes])
    fig, ax = plt.subplots(1, 2, figsize=(11, 3.8))
    ax[0].plot(ep, ret, lw=1)
    ax[0].set_xlabel("episode")
    ax[0].set_ylabel("accumulated reward")
    ax[0].set_title("(a) accumulated reward")
    ax[1].plot(ep, dec, lw=1, label="mean decision")
    stars = np.array([getattr(e, "omega_star", np.nan) for e in episodes], dtype=float)
    if omega_star is None and np.isfinite(stars).any() and np.nanstd(stars) > 0:  # a new trainee every episode
        ax[1].plot(ep, stars, ".", color="0.5", ms=3, label="ω* of the episode's trainee")
    if omega_star is not None and np.isfinite(omega_star):
        ax[1].axhline(omega_star, color="g", ls="--", lw=1, label=f"ω* = {omega_star:.3f}")
    if selected is not None:
        for a in ax:
            a.axvline(selected, color="k", ls=":", lw=1, label=f"kept: episode {selected}")
    ax[1].set_xlabel("episode")
    ax[1].set_ylabel("mean decision ω")
    ax[1].set_ylim(0, 1)
    ax[1].legend(fontsize=8)
    ax[1].set_title("(b) average decision")
    if title:
        fig.suptitle(title)
    return _save(plt, fig, path)


def _save(plt, fig, path: str | os.PathLike) -> Path:
    """Lay out, write (its folder made if needed) and close a figure."""
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_regulation(path: str | os.PathLike, traces_by_case: dict, omega_star: dict, title: str = "") -> Path:
    """Decisions over time from random starts, one panel per case, as in Figs. 15–17."""
    plt = _plt()
    n = len(traces_by_case)
    fig, axes = plt.subplots(1, n, figsize=(4.2 * n, 3.4), squeeze=False)
    for ax, (case, traces) in zip(axes[0], traces_by_case.items()):
        for tr in traces:
            ax.plot(np.arange(1, len(tr.proposed) + 1), tr.proposed, lw=0.9)
        ax.axhline(omega_star[case], color="k", ls="--", lw=1, label=f"ω* = {omega_star[case]:.3f}")
        ax.set_ylim(0, 1)
        ax.set_xlabel("decision step (s)")
        ax.set_title(f"case {case}" if case in SCENARIOS else str(case))  # a case's name, or the caller's label
        ax.legend(fontsize=8, loc="lower right")
    axes[0][0].set_ylabel("agent decision ω")
    if title:
        fig.suptitle(title)
    return _save(plt, fig, path)


def plot_deviation(path: str | os.PathLike, with_agent: dict, without_agent: dict, limits: dict) -> Path:
    """Window deviation Δ/ε with and without the agent, one panel per case, as in Fig. 18."""
    plt = _plt()
    n = len(with_agent)
    cols = min(n, 4)
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.0 * rows), squeeze=False)
    for ax, case in zip(axes.ravel(), with_agent):
        ax.plot(np.asarray(without_agent[case]) / limits[case], lw=0.8, color="tab:red", label="without agent (ω = ζ)")
        ax.plot(np.asarray(with_agent[case]) / limits[case], lw=0.8, color="tab:blue", label="with agent + safety")
        ax.axhline(1.0, color="k", ls="--", lw=1)
        ax.set_title(f"case {case}")
        ax.set_xlabel("window")
        ax.set_ylabel("Δ / ε")
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    axes[0][0].legend(fontsize=7)
    return _save(plt, fig, path)


def plot_against_bound(path: str | os.PathLike, first: dict, title: str = "") -> Path:
    """ω per window of each policy against the clairvoyant bound, for one trainee."""
    plt = _plt()
    b = np.asarray(first["bounds"])
    fig, ax = plt.subplots(figsize=(11, 3.8))
    k = np.arange(1, b.size + 1)
    ax.fill_between(k, 0, b, step="mid", color="0.88", label="clairvoyant bound b_k")
    # the agent on top, the maximum above the rules it is compared with, the rules dashed: no line hides another
    style = {"agent": (1.6, "-", 5), "constant ζ": (1.1, "-", 4), "previous window": (1.0, (0, (4, 2)), 3),
             "constant ω*": (1.0, (0, (1, 1.5)), 2)}
    for name, tr in first["traces"].items():
        eff = np.sum(tr.omega) / max(float(np.sum(b[: tr.omega.size])), 1e-12)
        lw, ls, z = style.get(name, (1.0, "-", 2))
        ax.step(np.arange(1, tr.omega.size + 1), tr.omega, where="mid", lw=lw, ls=ls, zorder=z,
                label=f"{name} (η = {eff:.3f})")
    m = first["model"]
    ax.set_xlabel("window")
    ax.set_ylabel("applied ω (window mean)")
    ax.set_ylim(0, 1.05)
    ax.set_title(title or f"held-out trainee: {m.kind}, {m.task}, ε = {m.rmse_limit * 100:.2f} cm, seed {m.seed}")
    # the legend below the axes, never over the curves (the agent's dips are at the bottom of the plot)
    ax.legend(fontsize=8, ncol=5, loc="upper center", bbox_to_anchor=(0.5, -0.2), frameon=False)
    return _save(plt, fig, path)

