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
    srv.warm_up()  # as serve does: the first HELLO's imports would let the unpaced station outrun the socket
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


def _regulation_folder(folder):
    folder.mkdir()
    (folder / "regulation.csv").write_text("run,step,skill,applied,decision,deviation_m\n0,0,0.5,0.4,0.4,0.001\n"
                                           "0,1,0.6,0.5,0.5,0.0012\n")
    (folder / "summary.json").write_text(json.dumps({"rmse_limit_m": 0.002}))
    return folder


def test_report_never_reads_outside_its_folder_through_a_link_a_fifo_or_a_device(tmp_path):
    # finding: `dualtrain report DIR` followed symlinks out of the folder (a secret embedded as base64 in the
    # "self-contained" report; /dev/zero read to MemoryError; a FIFO hung it)
    import os

    from dualtrain.cli import main

    secret = tmp_path / "secret.txt"
    secret.write_text("the password is hunter2")
    cases = {"a link to a file outside": lambda f: (f / "summary.json").symlink_to(secret),
             "a link to a device": lambda f: (f / "evil.png").symlink_to("/dev/zero"),
             "a FIFO": lambda f: os.mkfifo(f / "server.json"),
             "a linked figures folder": lambda f: (f / "figures").symlink_to(tmp_path)}
    refused = 0
    for k, (what, make) in enumerate(cases.items()):
        folder = _regulation_folder(tmp_path / f"case{k}")
        if what != "a link to a file outside":
            make(folder)
        else:
            (folder / "summary.json").unlink()
            make(folder)
        out = tmp_path / f"report{k}.html"
        rc = main(["report", str(folder), "--out", str(out)])
        if what == "a linked figures folder":  # skipped, not followed: the report has nothing of tmp_path's
            assert rc == 0 and "hunter2" not in out.read_text()
            continue
        assert rc == 2 and not out.exists(), what
        refused += 1
    assert refused == 3


def test_report_refuses_a_figure_that_is_not_a_png_and_files_beyond_their_caps(tmp_path):
    from dualtrain import report

    folder = _regulation_folder(tmp_path / "f")
    (folder / "fig.png").write_bytes(b"<script>alert(1)</script>")
    with pytest.raises(ValueError, match="PNG signature"):
        report.load_folder(folder)
    (folder / "fig.png").write_bytes(report.PNG_SIGNATURE + b"\0" * 16)
    assert len(report.load_folder(folder).figures) == 1
    with open(folder / "summary.json", "wb") as fh:  # sparse: 17 MB on paper, nothing on disk
        fh.truncate(report.MAX_JSON_BYTES + 1)
    with pytest.raises(ValueError, match="at most"):
        report.load_folder(folder)


@pytest.mark.parametrize("name, text", [
    ("regulation.csv", "step,skill\n0,0.5\n"),  # no run column: KeyError
    ("validation.json", '{"summary": [1, 2]}'),  # a list where an object is: TypeError/ValueError
    ("results.json", '{"cases": [1]}'),  # AttributeError
    ("results.json", '{"cases": [{"omega_star": "x"}]}'),  # a string where a number is
    ("results.json", "[" * 50000 + "]" * 50000),  # RecursionError
    ("decisions.csv", "\xff\xfe garbage"),  # not UTF-8
    ("summary.json", '{"rmse_limit_m": "0.002"}'),  # a string ε
])
def test_malformed_report_folders_are_refused_in_one_line(tmp_path, name, text):
    # finding: seven malformed report folders raised KeyError, AttributeError, … instead of a refusal
    from dualtrain.report import load_folder

    folder = _regulation_folder(tmp_path / "f")
    (folder / name).write_bytes(text.encode("latin-1"))
    with pytest.raises(ValueError, match=str(folder)):
        load_folder(folder)
