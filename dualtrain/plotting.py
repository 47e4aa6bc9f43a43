"""Trajectory comparison figures in the style of the paper's Figs. 4, 6, 8, 11 and 13."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

__all__ = ["plot_trajectories", "plot_scenario", "scenario_series"]

_STYLE = {
    "expert": dict(color="tab:red", linestyle="--", label="expert $X_E$"),
    "trainee": dict(color="tab:blue", linestyle="-", label="trainee $X_T$"),
    "fused": dict(color="tab:purple", linestyle="-", label="fused $X_R$"),
    "output": dict(color="black", linestyle=":", label="slave output $X_{out}$"),
    "desired": dict(color="tab:green", linestyle="-", label="desired $X_D$"),
}


def plot_trajectories(
    path: str | os.PathLike,
    *,
    expert: np.ndarray,
    trainee: np.ndarray,
    fused: np.ndarray | None = None,
    output: np.ndarray | None = None,
    desired: np.ndarray | None = None,
    title: str = "",
    units: str = "cm",
    plane: tuple[int, int] = (0, 1),
    overwrite: bool = False,
) -> Path:
    """Write a 3-D view and a 2-D projection of the trajectories as PNG.

    Parameters
    ----------
    path : path-like
        PNG file to write; an existing file is kept unless ``overwrite``.
    expert, trainee : ndarray (N, 3), metres
    fused, output, desired : ndarray (N, 3), optional
    title : str
    units : {"m", "cm", "mm"}
        Unit of the axes.
    plane : (int, int)
        Axes of the 2-D projection (0 = x, 1 = y, 2 = z).
    overwrite : bool

    Returns
    -------
    Path written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from shared_control.recording import UNITS

    path = Path(path)
    if not path.suffix:
        path = path.with_suffix(".png")  # what matplotlib would write: check that file, not the bare name
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists; pass overwrite=True to replace it")
    scale = 1.0 / UNITS[units]
    series = {"expert": expert, "trainee": trainee, "fused": fused, "output": output, "desired": desired}
    series = {k: np.asarray(v) * scale for k, v in series.items() if v is not None}
    fig = plt.figure(figsize=(11, 4.8))
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    ax2 = fig.add_subplot(1, 2, 2)
    names = "xyz"
    for key, xyz in series.items():
        ax3.plot(xyz[:, 0], xyz[:, 1], xyz[:, 2], linewidth=1.0, **_STYLE[key])
        ax2.plot(xyz[:, plane[0]], xyz[:, plane[1]], linewidth=1.0, **_STYLE[key])
    ax3.set_xlabel(f"x ({units})")
    ax3.set_ylabel(f"y ({units})")
    ax3.set_zlabel(f"z ({units})")
    ax3.set_title("(a) operation track in space")
    ax2.set_xlabel(f"{names[plane[0]]} ({units})")
    ax2.set_ylabel(f"{names[plane[1]]} ({units})")
    ax2.set_title(f"(b) {names[plane[0]]}{names[plane[1]]}-plane")
    ax2.set_aspect("equal", adjustable="datalim")
    ax2.grid(True, alpha=0.3)
    ax2.legend(loc="best", fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def scenario_series(scenario, *, omega: float | None = None, seconds: float = 30.0,
                    omega_name: str = "a constant ω") -> dict:
    """What :func:`plot_scenario` draws, as :func:`plot_trajectories`' keywords: the first ``seconds`` of a
    built-in scenario's expert, trainee, desired trajectory (scenario III) and, with ``omega``, the fused command
    X_R at that constant authority, and the title (up to about 3 MB at 30 s: what a process that already generated
    the scenario hands back, so that the one drawing it does not generate it again; a slice pickles only its own
    rows)."""
    from shared_control.fusion import fuse

    tr = scenario.generate()
    n = min(int(round(seconds / scenario.dt)), tr.t.size)
    title = (f"Case {scenario.name}: Φ_Δ = {tr.measured_skill:.2f}, ε = {scenario.rmse_limit * 100:.2f} cm"
             + ("" if omega is None else f"; X_R at {omega_name} = {omega:.2f}"))
    return {"expert": tr.expert[:n], "trainee": tr.trainee[:n],
            "fused": None if omega is None else fuse(tr.expert[:n], tr.trainee[:n], omega),
            "desired": None if tr.desired is None else tr.desired[:n], "title": title}


def plot_scenario(path: str | os.PathLike, scenario, *, omega: float | None = None, seconds: float = 30.0,
                  overwrite: bool = False, omega_name: str = "a constant ω") -> Path:
    """The paper's trajectory comparison (Figs. 4, 6, 8, 11, 13) for a built-in scenario.

    Plots the first ``seconds`` of the expert, the trainee, the desired
    trajectory (scenario III) and, with ``omega``, the fused command X_R at
    that constant authority, named in the title by ``omega_name`` (e.g. "the optimal constant ω*")
    (:func:`scenario_series`).
    """
    return plot_trajectories(path, **scenario_series(scenario, omega=omega, seconds=seconds, omega_name=omega_name),
                             overwrite=overwrite)
