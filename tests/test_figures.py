"""dualtrain.figures: what the figures show is readable (no legend over the curves, no line hidden under another) and
says what it is (ω* named as ω*)."""

import numpy as np


def _traces(n=60):
    from rl.training import RegulationTrace

    rng = np.random.default_rng(0)
    b = np.clip(0.6 + 0.3 * np.sin(np.arange(n) / 5), 0.05, 1.0)
    z = np.zeros(n)

    def trace(omega):
        return RegulationTrace(omega=omega, proposed=omega, deviation=z, skill=z, reward=z, guard_samples=z,
                               intervened=z.astype(bool), filter_samples=z, omega_variation=z, violations=0,
                               initial_omega=0.0)

    agent = np.where(rng.random(n) < 0.2, 0.02, b)  # dips to the bottom, where a legend used to sit
    return b, {"agent": trace(agent), "constant ζ": trace(np.minimum(b + 0.02, 1)), "constant ω*": trace(0.1 + z),
               "previous window": trace(np.minimum(b + 0.02, 1))}


def test_the_heldout_figures_legend_is_outside_the_curves_and_no_policy_hides_another(tmp_path, monkeypatch):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dualtrain import figures
    from shared_control.nonstationary import heldout_trainees

    b, traces = _traces()
    kept = {}
    monkeypatch.setattr(plt, "close", lambda fig: kept.setdefault("fig", fig))
    figures.plot_against_bound(tmp_path / "h.png", {"bounds": b, "traces": traces, "model": heldout_trainees()[0]})
    fig = kept["fig"]
    ax = fig.axes[0]
    renderer = fig.canvas.get_renderer()
    legend, frame = ax.get_legend().get_window_extent(renderer), ax.get_window_extent(renderer)
    assert legend.y1 <= frame.y0 and legend.y0 >= 0  # below the axes, inside the figure
    lines = {ln.get_label().split(" (")[0]: ln for ln in ax.get_lines()}
    assert len(lines) == 4
    order = sorted(lines, key=lambda k: lines[k].get_zorder(), reverse=True)
    assert order[:2] == ["agent", "constant ζ"]  # the agent on top, the maximum above the rules
    assert lines["previous window"].get_linestyle() != lines["constant ζ"].get_linestyle()


def test_a_trajectory_figure_names_omega_star_as_omega_star(tmp_path, monkeypatch):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dualtrain.plotting import plot_scenario
    from shared_control import get_scenario

    kept = {}
    monkeypatch.setattr(plt, "close", lambda fig: kept.setdefault("fig", fig))
    plot_scenario(tmp_path / "t.png", get_scenario("III-1"), omega=0.6, seconds=2.0,
                  omega_name="the optimal constant ω*")
    title = kept["fig"]._suptitle.get_text()
    assert "ω* = 0.60" in title and "optimal constant" in title


def test_a_scenarios_series_are_its_first_seconds_and_the_fusion_at_omega():
    """What a worker hands back for the trajectory figure: the scenario's own samples, Eq. (1) at ω, the title."""
    from dualtrain.plotting import scenario_series
    from shared_control import get_scenario

    sc = get_scenario("III-1")
    tr = sc.generate()
    s = scenario_series(sc, omega=0.6, seconds=2.0, omega_name="the optimal constant ω*")
    n = 2000
    assert s["expert"].shape == s["trainee"].shape == s["desired"].shape == s["fused"].shape == (n, 3)
    np.testing.assert_array_equal(s["expert"], tr.expert[:n])
    np.testing.assert_array_equal(s["desired"], tr.desired[:n])
    np.testing.assert_allclose(s["fused"], 0.4 * tr.expert[:n] + 0.6 * tr.trainee[:n], rtol=0, atol=1e-15)  # Eq. (1)
    assert s["title"].endswith("X_R at the optimal constant ω* = 0.60")
    bare = scenario_series(sc, seconds=1.0)  # no ω: no fused command (the same scenario: generated once)
    assert bare["fused"] is None and bare["expert"].shape == (1000, 3) and "X_R" not in bare["title"]
