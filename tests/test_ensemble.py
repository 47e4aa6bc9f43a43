"""rl.ensemble: the median of several agents' proposals, saved and loaded as a folder that is checked first."""

import json
import math

import numpy as np
import pytest
import torch

from rl.checkpoint import CheckpointError
from rl.ddpg import DDPG, DDPGConfig
from rl.ensemble import ENSEMBLE_MANIFEST, MedianEnsemble

SMALL = DDPGConfig(hidden=(8,))


def _agents(n=3, obs_dim=3):
    return [DDPG(obs_dim, 1, DDPGConfig(hidden=(8,), seed=s)) for s in range(n)]


def _constant(omega_hat: float) -> DDPG:
    agent = DDPG(3, 1, SMALL)
    with torch.no_grad():
        agent.actor.net[-1].weight.zero_()
        agent.actor.net[-1].bias.fill_(math.log(omega_hat / (1.0 - omega_hat)))
    return agent


def test_the_ensemble_proposes_the_median_of_its_members():
    members = _agents(5)
    ens = MedianEnsemble(members)
    rng = np.random.default_rng(0)
    compared = 0
    for _ in range(40):
        obs = rng.uniform(0, 1, 3).astype(np.float32)
        want = float(np.median([m(obs) for m in members]))
        assert ens(obs) == pytest.approx(want, abs=1e-7)
        compared += 1
    assert compared == 40 and len(ens) == 5 and ens.obs_dim == 3
    assert MedianEnsemble([_constant(0.2), _constant(0.9), _constant(0.4)])(np.zeros(3)) == pytest.approx(0.4)
    assert MedianEnsemble([_constant(0.2), _constant(0.6)])(np.zeros(3)) == pytest.approx(0.4)  # the middle two


def test_members_of_different_observations_are_refused():
    with pytest.raises(ValueError, match="obs_dim"):
        MedianEnsemble(_agents(1, 3) + _agents(1, 8))
    with pytest.raises(ValueError, match="at least one"):
        MedianEnsemble([])


def test_an_ensemble_round_trips_through_its_folder_and_its_numpy_policy(tmp_path):
    ens = MedianEnsemble(_agents(3, obs_dim=8))
    ens.save(tmp_path / "ens", {"seed": "0"})
    with pytest.raises(FileExistsError):
        ens.save(tmp_path / "ens")
    again = MedianEnsemble.load(tmp_path / "ens")
    live = again.numpy_policy()
    assert again.obs_dim == live.obs_dim == 8
    rng = np.random.default_rng(1)
    for _ in range(10):
        obs = rng.uniform(0, 1, 8).astype(np.float32)
        assert again(obs) == pytest.approx(ens(obs), abs=1e-7) and live(obs) == pytest.approx(ens(obs), abs=1e-6)


def _saved(tmp_path):
    folder = tmp_path / "ens"
    MedianEnsemble(_agents(2)).save(folder)
    return folder


def test_a_member_whose_bytes_changed_is_refused_before_any_network_is_built(tmp_path):
    folder = _saved(tmp_path)
    member = folder / "member_1.safetensors"
    data = bytearray(member.read_bytes())
    data[-1] ^= 1
    member.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="SHA-256"):
        MedianEnsemble.load(folder)


def test_a_member_read_through_a_link_is_refused(tmp_path):
    folder = _saved(tmp_path)
    outside = tmp_path / "outside.safetensors"
    (folder / "member_0.safetensors").rename(outside)
    (folder / "member_0.safetensors").symlink_to(outside)
    with pytest.raises(CheckpointError, match="link"):
        MedianEnsemble.load(folder)


@pytest.mark.parametrize("manifest, match", [
    ("not json {", "not JSON"),
    (json.dumps({"format": "something else", "members": {}}), "manifest"),
    (json.dumps({"format": "dualtrain-ensemble", "members": {}}), "1 to 64"),
    (json.dumps({"format": "dualtrain-ensemble", "members": {f"member_{i}.safetensors": "0" * 64
                                                             for i in range(65)}}), "1 to 64"),
    (json.dumps({"format": "dualtrain-ensemble", "members": {"../member_0.safetensors": "0" * 64}}), "name"),
    (json.dumps({"format": "dualtrain-ensemble", "members": {"member_7.safetensors": "0" * 64}}), "missing"),
])
def test_a_bad_manifest_is_refused_naming_what_is_wrong(tmp_path, manifest, match):
    folder = _saved(tmp_path)
    (folder / ENSEMBLE_MANIFEST).write_text(manifest)
    with pytest.raises(CheckpointError, match=match):
        MedianEnsemble.load(folder)


def test_regulate_takes_an_ensembles_folder_from_the_command_line(tmp_path):
    from dualtrain.cli import main

    folder = _saved(tmp_path)
    out = tmp_path / "reg"
    assert main(["regulate", str(folder), "--scenario", "I-1", "--runs", "1", "--steps", "3", "--out", str(out),
                 "--no-progress"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["observation"] == "paper" and len(summary["per_run"]) == 1
    (folder / ENSEMBLE_MANIFEST).write_text("{")
    assert main(["regulate", str(folder), "--scenario", "I-1", "--out", str(tmp_path / "r2")]) == 2


def test_a_manifest_or_member_that_is_a_link_or_too_large_is_refused_unread(tmp_path, monkeypatch):
    import rl.ensemble as E

    folder = _saved(tmp_path)
    real = tmp_path / "real.json"
    (folder / ENSEMBLE_MANIFEST).rename(real)
    (folder / ENSEMBLE_MANIFEST).symlink_to(real)
    with pytest.raises(CheckpointError, match="link"):
        MedianEnsemble.load(folder)
    (folder / ENSEMBLE_MANIFEST).unlink()
    real.rename(folder / ENSEMBLE_MANIFEST)
    assert len(MedianEnsemble.load(folder)) == 2
    monkeypatch.setattr(E, "_MEMBER_MAX", 1000)  # members are larger than this
    with pytest.raises(CheckpointError, match="larger than 1000 bytes"):
        MedianEnsemble.load(folder)


def test_the_bytes_loaded_are_the_bytes_checked(tmp_path, monkeypatch):
    """A member swapped for another valid checkpoint after its hash was checked is not what gets loaded."""
    import rl.ensemble as E

    folder = _saved(tmp_path)
    obs = np.array([0.3, 0.4, 0.5], np.float32)
    was = DDPG.load(folder / "member_0.safetensors")(obs)
    other = DDPG(3, 1, DDPGConfig(hidden=(8,), seed=99))
    other_file = other.save(tmp_path / "other.safetensors")
    assert other(obs) != pytest.approx(was)
    read = E._read_file

    def read_then_swap(path, cap):
        data = read(path, cap)
        if path.name == "member_0.safetensors":  # after the check, the file on disk is replaced
            path.write_bytes(other_file.read_bytes())
        return data

    monkeypatch.setattr(E, "_read_file", read_then_swap)
    ens = MedianEnsemble.load(folder)
    assert ens.members[0](obs) == pytest.approx(was)  # the checked bytes, not the swapped-in agent
    assert DDPG.load(folder / "member_0.safetensors")(obs) == pytest.approx(other(obs))  # the swap did happen


def test_more_than_ten_members_load_in_the_order_they_were_saved(tmp_path):
    """member_10 comes after member_9, not after member_1: the members keep their order (and their own metadata)."""
    values = [0.05 + 0.07 * i for i in range(12)]
    MedianEnsemble([_constant(v) for v in values]).save(tmp_path / "ens", {"run": "x"},
                                                        member_metadata=[{"i": str(i)} for i in range(12)])
    ens = MedianEnsemble.load(tmp_path / "ens")
    obs = np.zeros(3, np.float32)
    assert [round(m(obs), 6) for m in ens.members] == pytest.approx([round(v, 6) for v in values], abs=1e-5)
    assert [m.metadata["i"] for m in ens.members] == [str(i) for i in range(12)] and ens.metadata["run"] == "x"
    with pytest.raises(ValueError, match="member_metadata names 2 members, the ensemble has 12"):
        MedianEnsemble([_constant(v) for v in values]).save(tmp_path / "bad", member_metadata=[{}, {}])
