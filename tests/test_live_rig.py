"""A rig's settings block reaches the 1 kHz loop: ``serve --rig`` and ``station --rig`` on loopback.

The rig's rate limit, continuity contract and workspace box (none of them the defaults) are enforced by the
station's core, as its log shows; the server compares every setting of the station's HELLO with the rig's and
refuses a station with any one of them changed, naming it, and tells the station why.
"""

import json
import shutil
import subprocess
import sys
from dataclasses import fields, replace

import numpy as np
import pytest

from live import protocol as P
from live.server import rig_check
from live.station import build_station, settings_args
from rtcore import lib
from shared_control.continuity import ContinuityConfig
from shared_control.rig import load_rig
from shared_control.settings import Settings

needs_cc = pytest.mark.skipif(shutil.which("gcc") is None and shutil.which("cc") is None, reason="needs a C compiler")

RIG = """[rig]
name = "narrow"
[safety]
rate_limit = 2.0
workspace_m = [0.06, 0.12, 0.12]
decision_timeout_s = 0.2
[continuity]
step_max = 0.05
v_max = 0.2
"""


def _changed(settings: Settings):
    """The block with each one of its settings changed, and the name a refusal must give it."""
    for f in fields(Settings):
        if f.name == "continuity":
            for g in fields(ContinuityConfig):
                v = getattr(settings.continuity, g.name)
                new = v + 1 if g.name == "bridge_samples" else (v * 0.5 if g.name != "d_band" else v + 1e-4)
                yield f"continuity.{g.name}", replace(settings, continuity=replace(settings.continuity,
                                                                                   **{g.name: new}))
        elif f.name == "workspace":
            for k, axis in enumerate("xyz"):
                box = list(settings.workspace)
                box[k] *= 0.5
                yield f"workspace.{axis}", replace(settings, workspace=tuple(box))
        elif f.name == "window":
            yield "window", replace(settings, window=settings.window * 2)
        else:
            v = getattr(settings, f.name)
            yield f.name, replace(settings, **{f.name: v * 0.5 if v > 0 else 0.1})


def test_a_station_with_any_one_setting_changed_is_refused_naming_it(tmp_path):
    (tmp_path / "rig.toml").write_text(RIG)
    rig = load_rig(tmp_path / "rig.toml")
    fixed = replace(rig, fixes_rmse_limit=True)
    check = rig_check(fixed)
    assert check(P.Hello.of(rig.settings)) is None
    named = 0
    for name, settings in _changed(rig.settings):
        why = check(P.Hello.of(settings))
        assert why is not None and why.count("(the rig's") == 1 and f"{name} " in why, (name, why)
        named += 1
    assert named == 16  # every setting: 7 numbers (the time-outs among them), 6 of the contract, 3 of the box
    # a rig that leaves ε to the task takes a station at any ε
    assert rig_check(rig)(P.Hello.of(replace(rig.settings, rmse_limit=0.004))) is None


def test_the_station_program_takes_every_setting_and_its_help_states_the_settings_ranges():
    from shared_control.continuity import CONTRACT_RANGES
    from shared_control.settings import DEFAULT_SETTINGS, SETTING_RANGES

    out = subprocess.run([str(build_station()), "--help"], capture_output=True, text=True, check=True).stdout
    flags = {"dt": "--dt", "window": "--window", "rmse_limit": "--eps", "max_authority": "--zeta",
             "rate_limit": "--rate-limit", "decision_timeout": "--decision-timeout",
             "server_timeout": "--server-timeout", **{k: "--" + k.replace("_", "-") for k in CONTRACT_RANGES}}
    default = {**{k: getattr(DEFAULT_SETTINGS, k) for k in SETTING_RANGES if k != "workspace"},
               **{k: getattr(DEFAULT_SETTINGS.continuity, k) for k in CONTRACT_RANGES}}
    ranges = {**SETTING_RANGES, **CONTRACT_RANGES}
    compared = 0
    for name, flag in flags.items():
        line = next(x for x in out.splitlines() if x.strip().startswith(flag + " "))
        lo, hi = ranges[name][:2]
        assert f"in [{lo:g}, {hi:g}]" in line and f"(default {default[name]:g})" in line, line
        compared += 1
    assert f"each in [{SETTING_RANGES['workspace'][0]:g}, {SETTING_RANGES['workspace'][1]:g}]" in out
    assert compared == 13
    args = settings_args(DEFAULT_SETTINGS)
    assert len(args) == 2 * 14 and all(a.startswith("--") for a in args[::2])  # every setting, ε included
    rc = subprocess.run([str(build_station()), "--dt", "0.04", "--window", "0.01", "--omega", "1"],
                        capture_output=True, text=True)
    assert rc.returncode == 2 and "--window (0.01 s) must hold between 1 and" in rc.stderr  # not a SIGFPE


def _recording(path, n=3000):
    """3 s at 1 kHz: the trainee within the default box but outside the rig's (x > 0.06 m) from 1.6 s to 1.8 s,
    and a deviation step at 0.1 m/s (the default screen's 0.15 m/s takes it, the rig's 0.05 m/s does not) at 2.5 s."""
    t = np.arange(n) * 1e-3
    xe = np.stack([0.03 * np.sin(0.5 * t), 0.02 * np.cos(0.5 * t), 0 * t], 1)
    xt = xe + np.array([0.0005, 0.0, 0.0])
    xt[1600:1800, 0] = 0.08  # outside the rig's ±0.06 m in x, inside the default ±0.12 m
    xt[2500:, 0] += np.minimum(np.arange(n - 2500) * 1e-4, 0.0003)  # three steps of 0.1 mm per sample
    rows = "\n".join(",".join(f"{v:.9g}" for v in r) for r in np.column_stack([t, xe, xt]))
    path.write_text("t,expert_x,expert_y,expert_z,trainee_x,trainee_y,trainee_z\n" + rows + "\n")
    return path


@needs_cc
def test_serve_rig_and_station_rig_run_end_to_end_with_the_rigs_box_contract_and_rate_limit(tmp_path):
    (tmp_path / "rig.toml").write_text(RIG)
    rec = _recording(tmp_path / "rec.csv")
    key = P.write_key(tmp_path / "k.key")
    out = tmp_path / "served"
    proc = subprocess.Popen([sys.executable, "-m", "dualtrain", "serve", "--key", str(key), "--port", "0",
                             "--rig", str(tmp_path / "rig.toml"), "--constant", "1.0", "--out", str(out),
                             "--idle-timeout", "15", "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    station = [sys.executable, "-m", "dualtrain", "station", "--rig", str(tmp_path / "rig.toml"), "--"]
    try:
        line = proc.stdout.readline()
        assert "udp://" in line, proc.stderr.read()
        addr = line.split("udp://")[1].split(";")[0]
        common = ["--source", f"replay:{rec}", "--server", addr, "--key", str(key)]
        # one setting changed after the rig's flags (the last of a flag wins): refused, and told why
        bad = subprocess.run(station + common + ["--rate-limit", "1.5"], capture_output=True, text=True, timeout=60)
        assert bad.returncode == 1 and "refused the session: rig: rate_limit 1.5 (the rig's 2)" in bad.stderr
        assert json.loads(bad.stdout.splitlines()[-1])["stop_reason"] == "refused by the server"
        good = subprocess.run(station + common + ["--log", str(tmp_path / "log.csv"), "--pace", "lockstep"],
                              capture_output=True, text=True, timeout=60)
        rest, _ = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert good.returncode == 0, good.stderr
    s = json.loads(good.stdout.splitlines()[-1])
    served = json.loads(rest.strip().splitlines()[-1])
    assert served["refused_hellos"] == [
        "the station's HELLO disagrees with the rig profile: rate_limit 1.5 (the rig's 2)"]
    assert served["bye"]["ticks"] == 3000 and s["settings"]["rate_limit"] == 2.0 and s["violations"] == 0
    assert s["settings"]["workspace"] == [0.06, 0.12, 0.12] and s["settings"]["step_max"] == 0.05
    log = np.genfromtxt(tmp_path / "log.csv", delimiter=",", names=True)
    flags = log["flags"].astype(int)
    outside = (flags & lib.DT_RT_TRAINEE_FALLBACK) != 0
    assert outside[1600:1800].all() and not outside[:1600].any()  # the rig's box, not the default's
    bridged = (flags & lib.DT_RT_ACCEPTED) == 0
    assert bridged[2501:2504].all()  # the rig's step_max screened the 0.1 m/s steps the default takes
    rise = np.diff(log["omega"])
    assert rise.max() == pytest.approx(2.0e-3, rel=1e-9)  # the rig's rate limit: 2/s, twice the default's
