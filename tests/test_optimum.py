import math

import numpy as np
import pytest

from rl import optimal_constant_authority, optimal_engagement
from shared_control import SCENARIOS

M = 100


def _windows(levels, direction=(1.0, 0.0, 0.0)):
    """Deviation rows with a constant vector per window: window k has ‖D‖ = levels[k]."""
    d = np.repeat(np.asarray(levels, float), M)[:, None] * np.asarray(direction)
    return d


def test_expert_reference_by_hand():
    XE = np.zeros((3 * M, 3))
    XT = XE + _windows([0.001, 0.004, 0.002])
    opt = optimal_constant_authority(XE, XT, None, rmse_limit=0.002, max_authority=1.0, window_samples=M)
    assert opt.omega == pytest.approx(0.5)  # ε / max_k d_k = 0.002 / 0.004
    capped = optimal_constant_authority(XE, XT, None, 0.002, max_authority=0.3, window_samples=M)
    assert capped.omega == pytest.approx(0.3)  # min(ζ, ·)
    easy = optimal_constant_authority(XE, XE + _windows([0.0005] * 3), None, 0.002, 1.0, M)
    assert easy.omega == 1.0 and easy.omega_safe == pytest.approx(4.0)


def test_desired_reference_by_hand():
    # E = X_E − X_D = 0.001 along x in every window; D = X_T − X_E = 0.004 along y, orthogonal:
    # Δ(ω)² = 0.001² + (0.004 ω)² ≤ 0.002²  ⇒  ω ≤ √3 / 4
    XD = np.zeros((2 * M, 3))
    XE = XD + _windows([0.001, 0.001], (1, 0, 0))
    XT = XE + _windows([0.004, 0.004], (0, 1, 0))
    opt = optimal_constant_authority(XE, XT, XD, 0.002, 1.0, M)
    assert opt.omega == pytest.approx(math.sqrt(3) / 4, abs=1e-7)
    # anti-aligned trainee: Δ(ω) = |0.003 − 0.004 ω| is within 0.002 for ω ∈ [0.25, 1.25]: capped by ζ = 1
    XE2 = XD + _windows([0.003, 0.003], (1, 0, 0))
    XT2 = XE2 + _windows([0.004, 0.004], (-1, 0, 0))
    opt2 = optimal_constant_authority(XE2, XT2, XD, 0.002, 1.0, M)
    assert opt2.omega == pytest.approx(1.0) and opt2.infeasible_windows == 0
    # expert alone beyond ε in one window: reported, excluded
    XE3 = XD + _windows([0.001, 0.003], (1, 0, 0))
    XT3 = XE3 + _windows([0.004, 0.0], (0, 1, 0))
    assert optimal_constant_authority(XE3, XT3, XD, 0.002, 1.0, M).infeasible_windows == 1


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_scenarios_optimum_is_the_papers_omega(name):
    sc = SCENARIOS[name]
    assert optimal_engagement(sc) == pytest.approx(sc.paper_omega, abs=0.005)


def _omega_star_by_search(expert, trainee, desired, eps, zeta, M, grid=101):
    """ω* from its definition, by brute force: the largest constant ω in [0, ζ] at which every window's RMSE of
    X_R = X_E + ω (X_T − X_E) against the reference stays within ε (windows the expert alone breaks excluded); a
    grid, then bisection at its edge.  Independent of rl.optimum's closed form."""
    ref = expert if desired is None else desired
    n = len(expert) // M * M
    e, d = (expert - ref)[:n].reshape(-1, M, 3), (trainee - expert)[:n].reshape(-1, M, 3)
    keep = np.sqrt((e ** 2).sum(axis=2).mean(axis=1)) <= eps

    def ok(w):
        rmse = np.sqrt(((e[keep] + w * d[keep]) ** 2).sum(axis=2).mean(axis=1))
        return bool(np.all(rmse <= eps))

    ws = np.linspace(0.0, zeta, grid)
    feasible = [ok(w) for w in ws]
    best = max(k for k, f in enumerate(feasible) if f)
    if best == grid - 1:
        return zeta
    lo, hi = ws[best], ws[best + 1]
    for _ in range(40):  # (ζ / 100) / 2^40: far below the 1e-6 compared
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return lo


@pytest.mark.parametrize("name", ["II-2", "III-1"])
def test_the_envs_omega_star_is_the_largest_constant_authority_that_keeps_every_window_within_eps(name):
    from rl import EngagementEnv

    sc = SCENARIOS[name]
    tr = sc.generate()
    oracle = _omega_star_by_search(tr.expert, tr.trainee, tr.desired, sc.rmse_limit, sc.max_authority,
                                   sc.window_samples)
    env = EngagementEnv(scenario=name)
    env.reset(seed=0)
    assert optimal_engagement(env) == pytest.approx(oracle, abs=1e-6)
    assert 0.0 < oracle < sc.max_authority  # a binding window: the search found an edge, not the cap
    with pytest.raises(ValueError):
        optimal_engagement(EngagementEnv(scenario=name, trainee="learning"))


def _reward_by_grid(XE, XT, XD, eps, cfg, zeta, grid, star=None):
    """Eq. (8) with its penalty for each constant ω of ``grid``, from the command itself: window RMSEs of
    (1 − ω) X_E + ω X_T − X_ref (independent of the deviation coefficients reward_optimum uses); ``star`` the
    session's ω* the "session" excess is priced against."""
    ref = XE if XD is None else XD
    K = XE.shape[0] // M
    out = []
    for w in grid:
        err = (1 - w) * XE + w * XT - ref
        d = np.sqrt((err[: K * M] ** 2).sum(1).reshape(K, M).mean(1))
        if cfg.violation_excess == "authority":  # ω (1 − ε/Δ) over ε, ω/2 past 2ε
            excess = np.where(d > eps, w * np.clip(1 - eps / np.maximum(d, 1e-300), 0, 0.5), 0.0)
        elif cfg.violation_excess == "session":  # ω − ω* for every window, ω/2 past 2ω*
            excess = np.full(K, min(max(0.0, w - star), w / 2))
        else:
            excess = np.clip(d / eps - 1, 0, 1)
        out.append(np.mean(w - d / cfg.length_unit - cfg.violation_penalty * excess))
    return np.array(out)


def test_the_rewards_optimum_by_hand_two_windows():
    # d = (1, 2) mm, ε = 2 mm: the bounds are 2 and 1, ζ = 1.5. Above ω = 1 the second window is penalised:
    # r̄(ω) = ω (1 − 1.5 mm / u) − (p_v / 2)(ω − 1) for ω ∈ [1, 1.5], slope 1 − 0.0015/u − p_v/2
    from rl import reward_optimum
    from rl.reward import RewardConfig

    XE = np.zeros((2 * M, 3))
    XT = XE + _windows([0.001, 0.002])
    for pv, expected in ((1.0, 1.5), (3.0, 1.0)):  # slope 0.485 > 0 runs to ζ; −0.515 < 0 stops at the bound
        cfg = RewardConfig(violation_penalty=pv, length_unit=0.1)
        assert reward_optimum(XE, XT, None, 0.002, cfg, 1.5, M) == pytest.approx(expected, abs=1e-12)


def test_the_rewards_optimum_with_the_excess_in_authority_by_hand_two_windows():
    # d = (1, 4) mm, ε = 2 mm: the bounds are 2 and 0.5, ζ = 1. On [0.5, 1] the second window is penalised, its
    # relative excess 2ω − 1 and its authority excess ω − 0.5: r̄(ω) = ω (1 − 2.5 mm / u) − (p_v / 2)·excess,
    # slope 0.975 − p_v (relative) or 0.975 − p_v / 2 (authority) at u = 1 dm
    from rl import reward_optimum
    from rl.reward import RewardConfig

    XE = np.zeros((2 * M, 3))
    XT = XE + _windows([0.001, 0.004])
    for excess, expected in (("relative", 0.5), ("authority", 1.0)):  # p_v = 1.5: slopes −0.525 and +0.225
        cfg = RewardConfig(violation_penalty=1.5, length_unit=0.1, violation_excess=excess)
        assert reward_optimum(XE, XT, None, 0.002, cfg, 1.0, M) == pytest.approx(expected, abs=1e-12)


def test_the_rewards_optimum_is_the_best_constant_on_a_fine_grid_and_omega_star_under_a_stiff_penalty():
    from rl import reward_optimum
    from rl.reward import RewardConfig

    rng = np.random.default_rng(2)
    K = 30
    levels = 0.002 * (1 + 0.05 * rng.standard_normal(K))  # window RMSEs that spread, as a trainee's do
    compared = 0
    for desired in (False, True):
        XE = np.cumsum(rng.normal(scale=1e-5, size=(K * M, 3)), axis=0)
        XT = XE + _windows(levels, (0.6, 0.8, 0.0)) + rng.normal(scale=2e-4, size=(K * M, 3))
        XD = XE - _windows(np.full(K, 0.0008), (0.0, 0.0, 1.0)) if desired else None
        for cfg in (RewardConfig(), RewardConfig(violation_penalty=2.0, length_unit=0.1),
                    RewardConfig(violation_penalty=4.0, length_unit=0.1, violation_excess="authority"),
                    RewardConfig(violation_penalty=40.0, length_unit=0.1, violation_excess="authority")):
            w = reward_optimum(XE, XT, XD, 0.002, cfg, 1.0, M)
            grid = np.linspace(0.0, 1.0, 4001)
            r = _reward_by_grid(XE, XT, XD, 0.002, cfg, 1.0, grid)
            mine = _reward_by_grid(XE, XT, XD, 0.002, cfg, 1.0, [w])[0]
            assert mine >= r.max() - 1e-12  # no constant on the grid earns more
            assert abs(w - grid[r.argmax()]) <= 1e-3
            compared += 1
        stiff = reward_optimum(XE, XT, XD, 0.002, RewardConfig(violation_penalty=1e4, length_unit=0.1), 1.0, M)
        star = optimal_constant_authority(XE, XT, XD, 0.002, 1.0, M).omega
        assert stiff == pytest.approx(star, abs=1e-9)  # one window over ε costs more than any gain: ω*
        assert reward_optimum(XE, XT, XD, 0.002, RewardConfig(), 1.0, M) > star + 0.01  # the spread pays
        stiff = RewardConfig(violation_penalty=1e4, length_unit=0.1, violation_excess="authority")
        assert reward_optimum(XE, XT, XD, 0.002, stiff, 1.0, M) == pytest.approx(star, abs=1e-9)
    assert compared == 8


def test_the_rewards_optimum_priced_against_the_session_is_omega_star_at_any_penalty_above_the_slope():
    """The "session" excess prices every window's authority above ω*: r̄(ω) = ω − mean Δ_k(ω)/u below ω*,
    minus p_v (ω − ω*) above, so wherever p_v exceeds the engagement term's slope g (about 1) the optimum is ω*
    itself (these trainees' 2ω* is above ζ: the cap is not reached), with no pull towards a quantile of the
    window bounds; a penalty below it runs on to ζ. Checked against a grid of the reward built from the command
    itself, ω* from a bisection on the windows."""
    from rl import reward_optimum
    from rl.reward import RewardConfig

    rng = np.random.default_rng(5)
    K = 30
    levels = 0.002 * (1 + 0.05 * rng.standard_normal(K))
    compared = 0
    for desired in (False, True):
        XE = np.cumsum(rng.normal(scale=1e-5, size=(K * M, 3)), axis=0)
        XT = XE + _windows(levels, (0.6, 0.8, 0.0)) + rng.normal(scale=2e-4, size=(K * M, 3))
        XD = XE - _windows(np.full(K, 0.0008), (0.0, 0.0, 1.0)) if desired else None
        star = _omega_star_by_search(XE, XT, XD, 0.002, 1.0, M)
        assert 0.2 < star < 0.95  # a binding window, below ζ
        grid = np.linspace(0.0, 1.0, 4001)
        for pv, at_star in ((1.5, True), (4.0, True), (40.0, True), (0.5, False)):
            cfg = RewardConfig(violation_penalty=pv, length_unit=0.1, violation_excess="session")
            w = reward_optimum(XE, XT, XD, 0.002, cfg, 1.0, M)
            r = _reward_by_grid(XE, XT, XD, 0.002, cfg, 1.0, grid, star)
            assert _reward_by_grid(XE, XT, XD, 0.002, cfg, 1.0, [w], star)[0] >= r.max() - 1e-12
            assert abs(w - grid[r.argmax()]) <= 1e-3
            if at_star:
                assert w == pytest.approx(star, abs=1e-6)
            else:
                assert w > star + 0.02
            compared += 1
        window = RewardConfig(violation_penalty=4.0, length_unit=0.1, violation_excess="authority")
        assert reward_optimum(XE, XT, XD, 0.002, window, 1.0, M) > star + 0.01  # the per-window price's pull
    assert compared == 8


def test_the_session_price_past_twice_omega_star_is_capped_and_needs_twice_the_slope():
    """A weak trainee (ω* ≈ 0.2, so 2ω* < ζ = 1): past 2ω* the excess is capped at ω̄/2 and the mean reward's
    slope is g − p_v/2, so a penalty between g and 2g pays more at ζ than at ω*, and p_v ≥ 2 keeps ω*. Against the
    grid of the reward built from the command (its cap included)."""
    from rl import reward_optimum
    from rl.reward import RewardConfig

    rng = np.random.default_rng(9)
    K = 20
    XE = np.cumsum(rng.normal(scale=1e-5, size=(K * M, 3)), axis=0)
    XT = XE + _windows(0.01 * (1 + 0.03 * rng.standard_normal(K)), (0.6, 0.8, 0.0))  # d ≈ 1 cm, ε = 2 mm
    star = _omega_star_by_search(XE, XT, None, 0.002, 1.0, M)
    assert 0.15 < star < 0.25
    grid = np.linspace(0.0, 1.0, 4001)
    compared = 0
    for pv, want in ((1.2, 1.0), (2.0, star), (4.0, star)):  # g = 1 − 0.01/0.1 ≈ 0.9: 1.2 lies in (g, 2g)
        cfg = RewardConfig(violation_penalty=pv, length_unit=0.1, violation_excess="session")
        w = reward_optimum(XE, XT, None, 0.002, cfg, 1.0, M)
        r = _reward_by_grid(XE, XT, None, 0.002, cfg, 1.0, grid, star)
        assert abs(w - grid[r.argmax()]) <= 1e-3 and w == pytest.approx(want, abs=1e-6)
        compared += 1
    assert compared == 3


def test_a_window_with_a_missing_sample_is_left_out_of_omega_star_and_the_rewards_optimum():
    """A recording keeps a gap as NaN rows. The window holding it is left out: ω* and the reward's optimum are those
    of the same signals with that window cut out (an independent slice), not ζ (what a NaN RMSE made of ω* before);
    with every window holding one, both are NaN, and the session price then falls back to the window's own."""
    from rl import reward_optimum
    from rl.reward import RewardConfig

    rng = np.random.default_rng(4)
    K = 12
    XE = np.cumsum(rng.normal(scale=1e-5, size=(K * M, 3)), axis=0)
    XT = XE + _windows(0.003 * (1 + 0.05 * rng.standard_normal(K)), (0.6, 0.8, 0.0))
    XD = XE - _windows(np.full(K, 0.0005), (0.0, 0.0, 1.0))
    compared = 0
    for desired in (None, XD):
        for bad in (0, 5, K - 1):  # the gap's window
            gappy = XT.copy()
            gappy[bad * M + 17] = np.nan
            keep = np.r_[0 : bad * M, (bad + 1) * M : K * M]
            cut = (XE[keep], XT[keep], None if desired is None else desired[keep])
            got = optimal_constant_authority(XE, gappy, desired, 0.002, 1.0, M).omega
            assert got == pytest.approx(optimal_constant_authority(*cut, 0.002, 1.0, M).omega, abs=1e-9)
            assert 0.3 < got < 0.99
            for excess in ("authority", "session"):
                cfg = RewardConfig(violation_penalty=4.0, length_unit=0.1, violation_excess=excess)
                assert reward_optimum(XE, gappy, desired, 0.002, cfg, 1.0, M) == pytest.approx(
                    reward_optimum(*cut, 0.002, cfg, 1.0, M), abs=1e-9)
            compared += 1
    assert compared == 6
    holes = XT.copy()
    holes[::M] = np.nan
    assert np.isnan(optimal_constant_authority(XE, holes, None, 0.002, 1.0, M).omega)
    assert np.isnan(reward_optimum(XE, holes, None, 0.002, RewardConfig(violation_excess="session"), 1.0, M))
