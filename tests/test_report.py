"""``dualtrain report`` reads what ran: a served session's report gives the authority and the window RMSE the
station applied (rebuilt by the server from its telemetry), and agrees with the station's own summary."""

import json
import shutil
import threading

import pytest

from live import protocol as P
from live.server import DecisionServer, default_filter
from live.station import run_station
from shared_control import ConstantPolicy

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None and shutil.which("cc") is None, reason="needs gcc")


def _served_session(folder, seconds=6):
    """A loopback session whose proposals the station's guard must cut (always the maximum, no re-projection,
    a trainee twice ε off): the server's log and summary in ``folder``, and the station's summary."""
    key_file = P.write_key(folder / "k.key")
    srv = DecisionServer(P.read_key(key_file), ConstantPolicy(1.0), make_filter=default_filter,
                         log=folder / "decisions.csv")
    th = threading.Thread(target=srv.serve, kwargs={"timeout": 60, "idle_timeout": 10}, daemon=True)
    th.start()
    host, port = srv.address
    try:
        rc, station, err = run_station(["--server", f"{host}:{port}", "--key", str(key_file), "--seconds",
                                        str(seconds), "--deviation", "0.004", "--eps", "0.002",
                                        "--reproject-period", "0", "--pace", "lockstep"], timeout=60)
    finally:
        th.join(15)
        srv.close()
    assert rc == 0, err
    (folder / "server.json").write_text(json.dumps(srv.stats.summary()))
    return station, srv.stats


def test_a_served_sessions_report_agrees_with_the_stations_summary(tmp_path):
    from dualtrain.cli import main
    from dualtrain.report import load_folder

    served = tmp_path / "served"
    served.mkdir()
    station, stats = _served_session(served)
    assert station["guard_samples"] > 500  # the guard cut: what was applied is not what was decided
    if stats.applied["samples_lost"]:
        pytest.skip("loopback lost telemetry on this machine: the rebuilt windows hold lost samples")
    rec = load_folder(served)
    n = rec.numbers
    assert n["windows applied (from telemetry)"] == station["windows"] == 6
    assert abs(n["mean ω applied"] - station["mean_omega"]) <= 5e-5 + 1e-6  # the printed digits
    assert abs(stats.applied["mean_omega"] - station["mean_omega"]) <= 2e-6
    assert n["windows over ε"] == station["violations"] == 0
    assert abs(n["worst window RMSE/ε"] - station["worst_rmse_over_eps"]) <= 5e-5 + 1e-6
    assert n["guard-cut samples"] == station["guard_samples"]
    assert n["the station's BYE: windows, mean ω, windows over ε"] == (
        f"{station['windows']}, {station['mean_omega']:.4f}, {station['violations']}")
    # what the decisions observed is not what was applied (the decision's feedback takes the cuts out)
    observed = [float(r.split(",")[3]) for r in (served / "decisions.csv").read_text().splitlines()[1:]]
    assert max(abs(o - a) for o, a in zip(observed, rec.windows["omega"])) > 0.05
    out = tmp_path / "report.html"
    assert main(["report", str(served), "--out", str(out)]) == 0
    page = out.read_text()
    assert f"{n['mean ω applied']}" in page and "window RMSE/ε" in page and "the station&#x27;s BYE" in page


def test_a_served_log_without_the_applied_columns_is_refused_saying_why(tmp_path):
    from dualtrain.report import load_folder

    (tmp_path / "decisions.csv").write_text("session,window,phi,omega,delta_over_eps,action,proposed,"
                                            "omega_target,intervened\n1,1,0.5,0.5,0.9,1,1,0.8,1\n")
    with pytest.raises(ValueError, match="applied_omega"):
        load_folder(tmp_path)
