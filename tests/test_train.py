"""`yoho train --quick` on the real data (skipped where ../shared/data is absent)."""

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch")

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


@pytest.mark.skipif(not (DATA / "3dmatch_test_predator").is_dir(), reason="shared data not present")
def test_quick_training_exports_working_weights(tmp_path):
    from yoho.nn import YohoNetworks
    from yoho.train.trainer import TrainConfig, train

    out = tmp_path / "w.npz"
    result = train(TrainConfig(data_root=str(DATA), out=str(out), quick=True), log=lambda m: None)
    assert [h["stage"] for h in result["history"]] == ["backbone", "embedder", "regressor"]
    assert all(np.isfinite(h["loss"]) for h in result["history"])
    nets = YohoNetworks.load(out)
    hist = np.random.default_rng(0).random((3, 60, nets.patch_config.bin_features)).astype(np.float32)
    fl, d = nets.embed(nets.backbone(hist))
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-5)
    assert nets.config["n_train_patch_pairs"] > 0
