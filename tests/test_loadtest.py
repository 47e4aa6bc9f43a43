import shutil
import subprocess
import threading
from pathlib import Path

import pytest

from rl.loadtest import run_loadtest
from rl.server import EngagementServer, ServerConfig, live_session
from shared_control import ConstantPolicy, get_scenario
from shared_control.robot import LinearSlaveModel


def test_loopback_load_test_without_and_with_loss():
    clean = run_loadtest("I-1", seconds=1.0, loss=0.0, jitter_ms=0.2)
    assert clean.lost_commands == 0 and clean.samples_sent == 1998
    assert clean.violations == 0 and clean.unhandled_affected == 0
    assert clean.server["ticks"] >= 1000 and clean.server["malformed"] == 0
    lossy = run_loadtest("I-1", seconds=1.0, loss=0.05, jitter_ms=0.5, seed=1)
    assert lossy.samples_dropped > 50 and lossy.replies_dropped > 50
    assert lossy.lost_commands == 0 and lossy.violations == 0 and lossy.unhandled_affected == 0
    assert lossy.server["trainee_fallbacks"] + lossy.server["expert_holds"] >= lossy.samples_dropped
    with pytest.raises(ValueError, match="loss"):
        run_loadtest(loss=0.9)


@pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")
def test_the_c_client_compiles_and_talks_to_the_server(tmp_path):
    src = Path(__file__).resolve().parent.parent / "examples" / "c_client" / "dualtrain_client.c"
    exe = tmp_path / "client"
    subprocess.run(["cc", "-O2", "-Wall", "-Werror", "-o", str(exe), str(src), "-lm"], check=True)
    sc = get_scenario("I-1")
    server = EngagementServer(live_session(sc.rmse_limit, ConstantPolicy(0.5), slave=LinearSlaveModel(0.2)),
                              ServerConfig(port=0))
    host, port = server.bind()
    th = threading.Thread(target=server.serve, kwargs={"duration": 20.0, "idle_timeout": 0.5}, daemon=True)
    th.start()
    out = subprocess.run([str(exe), host, str(port), "500"], capture_output=True, text=True, timeout=30)
    th.join(10)
    assert out.returncode == 0, out.stdout + out.stderr
    assert ", 0 lost" in out.stdout and "commands on time" in out.stdout
    assert server.stats.ticks == 500
