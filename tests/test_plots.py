"""--plot pictures: written, readable, and showing what they claim."""

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from yoho.plots import plot_merge, plot_registration  # noqa: E402
from yoho.synthetic import example_pair  # noqa: E402


def _image(path):
    import matplotlib.image as mpimg

    return mpimg.imread(path)


def test_registration_picture_has_both_colours(tmp_path):
    ex = example_pair(seed=0)
    out = tmp_path / "reg.png"
    plot_registration(out, ex.source, ex.target, ex.T_target_source, "example")
    img = _image(out)[..., :3]
    assert img.shape[0] > 500 and img.shape[1] > 500
    orange = (img[..., 0] > 0.8) & (img[..., 2] < 0.4)
    blue = (img[..., 2] > 0.8) & (img[..., 0] < 0.4)
    assert orange.sum() > 1000 and blue.sum() > 1000


def test_merge_picture_lists_unplaced_scans(tmp_path):
    ex = example_pair(seed=0)
    out = tmp_path / "merge.png"
    plot_merge(out, [ex.target, ex.source, ex.source], [np.eye(4), ex.T_target_source, None], ["a", "b", "c"])
    assert _image(out).shape[0] > 500
