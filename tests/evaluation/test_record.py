"""EpisodeRecord validation, saving, and RecordBuilder thinning with exact minima."""

from __future__ import annotations

import numpy as np
import pytest
from helpers_evaluation import straight_record

from uav_subsume_env.evaluation import EpisodeRecord, RecordBuilder, episode_metrics


def test_shape_errors_name_the_field():
    rec = straight_record(T=5, U=2)
    with pytest.raises(ValueError, match="agl has shape"):
        rec.replace(agl=np.zeros((5, 3)))
    with pytest.raises(ValueError, match="activity"):
        rec.replace(activity=np.zeros((5, 2, 2), bool))


def test_save_load_roundtrip(tmp_path):
    rec = straight_record(T=7, U=2, crash_at=3).replace(
        footprints=(np.array([[0.0, 0], [10, 0], [10, 10]]),), tops=np.array([30.0])
    )
    back = EpisodeRecord.load(rec.save(tmp_path / "r.npz"))
    for k in ("t", "p_n", "alive", "collision_kind", "activity", "delta", "tops"):
        np.testing.assert_array_equal(getattr(back, k), getattr(rec, k))
    assert back.layers == rec.layers and back.agents == rec.agents
    assert back.seed == rec.seed and len(back.footprints) == 1
    assert episode_metrics(back).to_dict() == episode_metrics(rec).to_dict()


def _add(b, t, d, alive=True, agl=100.0):
    U = b.n_uavs
    b.add(
        t,
        np.zeros((U, 3)),
        np.full(U, alive),
        np.zeros(U, bool),
        np.zeros(U, np.int8),
        np.full(U, d),
        np.full(U, 50.0),
        np.full(U, agl),
        np.zeros((U, 1), bool),
        np.zeros((U, 4)),
    )


def test_builder_thins_but_keeps_exact_minima():
    b = RecordBuilder(1, ("waypoint",), every=3)
    dists = [9.0, 8.0, 2.0, 7.0, 6.0, 5.0, 4.0]
    for k, d in enumerate(dists):
        _add(b, 0.1 * k, d)
    rec = b.build(agents=("uav_0",))
    # kept: samples 0, 3, 6; sample 2's minimum folds into sample 3
    np.testing.assert_allclose(rec.t, [0.0, 0.3, 0.6])
    np.testing.assert_allclose(rec.uav_distance[:, 0], [9.0, 2.0, 4.0])
    assert episode_metrics(rec).min_uav_distance == pytest.approx(2.0)


def test_builder_keeps_forced_and_last_samples():
    b = RecordBuilder(1, ("waypoint",), every=10)
    for k in range(5):
        b.add(
            0.1 * k,
            np.zeros((1, 3)),
            [k < 3],
            [False],
            [0],
            [5.0],
            [50.0],
            [100.0],
            [[False]],
            np.zeros((1, 4)),
            force=(k == 3),
        )
    rec = b.build(agents=("uav_0",))
    np.testing.assert_allclose(rec.t, [0.0, 0.3, 0.4])
