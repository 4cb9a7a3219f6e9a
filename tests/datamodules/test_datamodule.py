import numpy as np
import pytest
import torch

from tests.conftest import make_dm, write_synthetic_dataset
from zoo.datamodules import PegInsertionDataModule, validate_batch
from zoo.datamodules.contract import BATCH_SHAPES
from zoo.datamodules.peg_insertion import SampleTable, fit_statistics
from zoo.errors import ConfigError, DatasetError


def test_batches_follow_the_contract(synthetic_dataset_dir):
    dm = make_dm(synthetic_dataset_dir)
    for loader in (dm.train_dataloader(), dm.val_dataloader(), dm.test_dataloader()):
        batch = next(iter(loader))
        assert set(batch) == set(BATCH_SHAPES)
        validate_batch(batch)
        for key in ("rgb", "depth", "force", "unpaired_force", "flow_mask"):
            assert 0.0 <= batch[key].min() and batch[key].max() <= 1.0, key
        assert set(batch["contact_next"].unique().tolist()) <= {0.0, 1.0}
    assert dm.robot_mask.shape == (1, 128, 128) and dm.robot_mask.dtype == torch.bool
    assert dm.normalizer.fitted


def test_splits_are_by_episode_and_deterministic(synthetic_dataset_dir):
    a, b = make_dm(synthetic_dataset_dir), make_dm(synthetic_dataset_dir)
    groups = {name: {r.group for r in refs} for name, refs in a.splits.items()}
    assert groups == {name: {r.group for r in refs} for name, refs in b.splits.items()}
    assert not (groups["train"] & groups["val"]) and not (groups["train"] & groups["test"])
    assert sum(len(g) for g in groups.values()) == 6
    seeds_train = [frozenset(r.group for r in make_dm(synthetic_dataset_dir, split_seed=s).splits["train"]) for s in range(4)]
    assert len(set(seeds_train)) > 1  # the split seed matters


def test_normalisation_uses_the_training_split_only(synthetic_dataset_dir):
    dm = make_dm(synthetic_dataset_dir)
    expected = fit_statistics(SampleTable(dm.splits["train"]))
    allsplits = fit_statistics(SampleTable([r for refs in dm.splits.values() for r in refs]))
    got = dm.normalizer.stats()
    np.testing.assert_allclose(got["force_lo"], expected["force_lo"], rtol=1e-5)
    np.testing.assert_allclose(got["proprio_mean"], expected["proprio_mean"], rtol=1e-5, atol=1e-6)
    assert not np.allclose(got["proprio_mean"], allsplits["proprio_mean"])


def test_force_is_clipped_to_percentiles(synthetic_dataset_dir):
    dm = make_dm(synthetic_dataset_dir)
    raw = torch.from_numpy(dm.datasets["train"].table.arrays["force"])
    scaled = dm.normalizer.force(raw)
    assert scaled.min() == 0.0 and scaled.max() == 1.0
    saturated = (scaled == 0).float().mean()
    assert 0.01 < saturated < 0.06  # ~3 % of readings sit below the 3rd percentile


def test_contact_weighted_sampling(synthetic_dataset_dir):
    dm = make_dm(synthetic_dataset_dir, contact_fraction=0.8)
    contact = dm.datasets["train"].table.in_contact
    sampler = dm.train_dataloader().sampler
    torch.manual_seed(0)
    drawn = np.array([contact[i] for _ in range(50) for i in sampler])
    assert abs(drawn.mean() - 0.8) < 0.03
    assert abs(contact.mean() - 0.8) > 0.1  # the raw share differs: weighting did the work


def test_unpaired_partner_is_far_and_from_another_episode(synthetic_dataset_dir):
    dm = make_dm(synthetic_dataset_dir)
    for split in ("train", "val"):
        ds = dm.datasets[split]
        t, pool = ds.table, ds.partners
        for i in range(len(ds)):
            j = ds.unpaired_index(i)
            assert t.episode_key[t.episode[i]] != pool.episode_key[pool.episode[j]]
            assert np.linalg.norm(t.ee[i] - pool.ee[j]) >= 0.06
    train = dm.datasets["train"]
    assert train.partners is train.table  # training never sees other splits' data
    # evaluation splits give the same partner every time
    ds = dm.datasets["val"]
    assert [ds.unpaired_index(i) for i in range(len(ds))] == [ds.unpaired_index(i) for i in range(len(ds))]
    # the batch's unpaired proprio is that partner's
    item = ds[0]
    j = ds.unpaired_index(0)
    raw = torch.from_numpy(ds.partners.arrays["proprio"][j : j + 1])
    torch.testing.assert_close(item["unpaired_proprio"], dm.normalizer.proprio(raw)[0])


def test_no_partner_far_enough_falls_back_to_the_farthest_with_one_warning(synthetic_dataset_dir):
    """Issue 13 row 11: small datasets work; the partner is the farthest frame of another episode."""
    dm = make_dm(synthetic_dataset_dir, unpaired_min_distance=10.0)
    with pytest.warns(UserWarning, match="no unpaired partner ≥ 10.0 m") as caught:
        for split in ("train", "val"):
            ds = dm.datasets[split]
            for i in range(len(ds)):
                j = ds.unpaired_index(i)
                t, pool = ds.table, ds.partners
                own = t.episode_key[t.episode[i]]
                other = pool.episode_key[pool.episode] != own
                assert other[j]
                dist = np.linalg.norm(pool.ee - t.ee[i], axis=1)
                assert dist[j] == dist[other].max()
    assert len([w for w in caught if "unpaired partner" in str(w.message)]) == 1


def test_bad_inputs(tmp_path):
    with pytest.raises(DatasetError, match="holds no"):
        make_dm(tmp_path)
    with pytest.raises(DatasetError, match="does not exist"):
        PegInsertionDataModule(data_dir=str(tmp_path / "nope"), collect_if_empty=False).setup()
    write_synthetic_dataset(tmp_path, episodes=2)
    with pytest.raises(DatasetError, match="at least 3"):
        make_dm(tmp_path)
    with pytest.raises(ConfigError, match="data.dir"):
        PegInsertionDataModule(data_dir=None)
    with pytest.raises(ConfigError, match="batch_size"):
        PegInsertionDataModule(data_dir=str(tmp_path), batch_size=0)
    with pytest.raises(ConfigError, match="split_fractions"):
        make_dm(tmp_path, split_fractions=(0.5, 0.1, 0.1))
    with pytest.raises(ConfigError, match="contact_fraction"):
        PegInsertionDataModule(data_dir=str(tmp_path), contact_fraction=2)


def test_a_truncated_file_in_the_directory_is_named(synthetic_dataset_dir):
    (synthetic_dataset_dir / "broken.h5").write_bytes(b"not hdf5 at all")
    with pytest.raises(DatasetError, match="broken.h5"):
        make_dm(synthetic_dataset_dir)


def test_non_finite_raw_sensor_becomes_nan_not_a_clipped_value(synthetic_dataset_dir):
    dm = make_dm(synthetic_dataset_dir)
    force = torch.zeros(1, 32, 6)
    force[0, 5, 2] = float("inf")
    out = dm.normalizer.force(force)
    assert torch.isnan(out[0, 5, 2]) and torch.isfinite(out[0, 4]).all()


def test_real_collected_data_follows_the_contract(tiny_dataset_dir):
    dm = make_dm(tiny_dataset_dir, batch_size=16)
    batch = next(iter(dm.train_dataloader()))
    validate_batch(batch)
    for key in ("rgb", "depth", "force"):
        assert torch.isfinite(batch[key]).all() and 0 <= batch[key].min() and batch[key].max() <= 1, key
    assert batch["rgb"].std() > 0.05 and batch["depth"].std() > 0.01  # real images, not constants
    assert dm.robot_mask.any() and not dm.robot_mask.all()
    # flow labels live on robot pixels only
    assert (batch["flow"] * (1 - batch["flow_mask"])).abs().max() == 0


def test_interrupted_default_collection_is_resumed(tmp_path, monkeypatch):
    """An empty dir gets the default collected; a dir whose default run was cut short is resumed."""
    calls = []

    def fake_collect(data_dir, **kw):
        calls.append(kw["episodes"])
        write_synthetic_dataset(data_dir, episodes=kw["episodes"], seed=kw["seed"])

    monkeypatch.setattr("zoo.collect.collect", fake_collect)
    dm = PegInsertionDataModule(data_dir=str(tmp_path), default_collection={"episodes": 4, "seed": 0})
    dm.prepare_data()
    assert calls == [4]
    dm.prepare_data()  # finished: nothing more to do
    assert calls == [4]
    (tmp_path / "peg_insertion_seed0.h5.journal").mkdir()  # what an interrupted run leaves
    dm.prepare_data()
    assert calls == [4, 4]


def test_split_tables_equal_tables_read_from_disk(synthetic_dataset_dir):
    dm = make_dm(synthetic_dataset_dir)
    for name, refs in dm.splits.items():
        got, want = dm.datasets[name].table, SampleTable(refs)
        assert list(got.episode_key) == list(want.episode_key)
        np.testing.assert_array_equal(got.episode, want.episode)
        np.testing.assert_array_equal(got.step, want.step)
        for key in SampleTable.KEYS:
            np.testing.assert_array_equal(got.arrays[key], want.arrays[key], err_msg=key)


def test_an_older_embedded_default_is_refused_not_trained_on(tmp_path):
    """The file of the embedded default collected with env settings the default no longer has
    (here the earlier randomised hole) is named with the differing setting; a dataset collected
    on purpose with other collection settings is used as it is."""
    from tests.conftest import make_episode
    from zoo.datamodules.hdf5 import EpisodeWriter, dataset_path

    collection = {"episodes": 2, "seed": 0, "noise": 0.03, "explore": {"burst_prob": 0.02}}
    writer = EpisodeWriter(dataset_path(tmp_path, 0), {"seed": 0, "env_config": {"hole_range": 0.025},
                                                       "collect_config": collection})
    for i in range(2):
        writer.write(make_episode(i))
    writer.finish()
    dm = PegInsertionDataModule(data_dir=str(tmp_path),
                                default_collection={**collection, "env": {"hole_range": 0.0}})
    with pytest.raises(DatasetError, match=r"env\.hole_range=0\.025 \(default now 0\.0\)"):
        dm.prepare_data()
    other = PegInsertionDataModule(data_dir=str(tmp_path),
                                   default_collection={**collection, "episodes": 24, "env": {"hole_range": 0.0}})
    other.prepare_data()  # not the embedded default's settings: nothing to refuse
