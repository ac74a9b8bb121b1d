"""Stereo depth: SGBM on a synthetic plane, left-right check, FoundationStereo adapter loading."""

from __future__ import annotations

import textwrap

import numpy as np
import pytest

from pwkit.annotate import (
    FoundationStereoConfig,
    FoundationStereoDepth,
    SGBMConfig,
    SGBMDepth,
    disparity_to_depth,
)
from pwkit.errors import ConfigError, FormatError, OptionalDependencyError

from .conftest import K_matrix, _texture, look_at, render_plane_views


def _pair(seed=0):
    rng = np.random.default_rng(seed)
    K = K_matrix()
    E = look_at((0.3, 0.8, 0.7), (0.45, 0.0, 0.0))
    left, right, depth = render_plane_views(E, K, _texture(rng, 480, 480), (0.4, 0.0, 0.05), _texture(rng, 32, 32))
    return left, right, depth, K


def test_sgbm_recovers_plane_depth():
    left, right, depth, K = _pair()
    est = SGBMDepth()(left, right, K, 0.12)
    m = est > 0
    assert m.mean() > 0.85  # the left padding keeps the first columns
    assert np.median(np.abs(est[m] - depth[m]) / depth[m]) < 0.01
    assert est.dtype == np.float32 and est.shape == depth.shape


def test_left_right_check_removes_inconsistent_pixels():
    left, right, depth, K = _pair()
    right = right.copy()
    right[60:120, 100:200] = 0  # a blanked region: no consistent match
    on = SGBMDepth(SGBMConfig(lr_tolerance=1.0))(left, right, K, 0.12)
    off = SGBMDepth(SGBMConfig(lr_tolerance=0.0, uniqueness=0))(left, right, K, 0.12)
    assert (on > 0).sum() < (off > 0).sum()
    bad_on = (on > 0) & (np.abs(on - depth) > 0.05 * depth)
    bad_off = (off > 0) & (np.abs(off - depth) > 0.05 * depth)
    assert bad_on.sum() < bad_off.sum()


def test_disparity_to_depth_invalid_and_range():
    d = np.array([[0.0, 10.0, 2.0, np.nan, 1.0, 5.0]], dtype=np.float32)
    z = disparity_to_depth(d, 100.0, 0.1, max_depth=4.0)
    # x - d < 0 at column 1; 5 m and 10 m beyond range at columns 2 and 4
    assert z.tolist() == [[0.0, 0.0, 0.0, 0.0, 0.0, 2.0]]


def test_sgbm_config_validation():
    with pytest.raises(ConfigError, match="block_size"):
        SGBMConfig(block_size=4)


# --- FoundationStereo through its loading code, with a stand-in network --------------------

STANDIN = """
import torch

class FoundationStereo(torch.nn.Module):
    '''Stand-in with the real call signature: predicts a constant disparity.'''

    def __init__(self, args):
        super().__init__()
        assert args.vit_size == "vits"
        self.disp = torch.nn.Parameter(torch.zeros(()))

    def forward(self, left, right, iters=32, test_mode=False):
        assert left.shape[-1] % 32 == 0 and left.shape[-2] % 32 == 0
        return self.disp.expand(left.shape[0], 1, *left.shape[-2:]) + 0 * left[:, :1]
"""


@pytest.fixture()
def fs_repo(tmp_path):
    import torch

    repo = tmp_path / "FoundationStereo"
    (repo / "core").mkdir(parents=True)
    (repo / "core" / "__init__.py").write_text("")
    (repo / "core" / "foundation_stereo.py").write_text(textwrap.dedent(STANDIN))
    run = tmp_path / "ckpt" / "23-51-11"
    run.mkdir(parents=True)
    (run / "cfg.yaml").write_text("vit_size: vits\nmax_disp: 416\n")
    torch.save({"model": {"disp": torch.tensor(12.0)}, "global_step": 7}, run / "model_best_bp2.pth")
    yield repo, run
    import sys

    sys.modules.pop("core.foundation_stereo", None)
    sys.modules.pop("core", None)
    if str(repo) in sys.path:
        sys.path.remove(str(repo))


def test_foundation_stereo_loads_run_folder_and_converts(fs_repo):
    repo, run = fs_repo
    est = FoundationStereoDepth(FoundationStereoConfig(checkpoint=str(run.parent), repo_dir=str(repo)))
    assert est.step == 7 and est.checkpoint.name == "model_best_bp2.pth"
    img = np.zeros((90, 150, 3), np.uint8)
    z = est(img, img, np.array([[120.0, 0, 75], [0, 120.0, 45], [0, 0, 1]]), 0.1)
    assert z.shape == (90, 150)
    assert np.allclose(z[:, 12:], 120 * 0.1 / 12, atol=1e-5) and np.all(z[:, :12] == 0)


def test_foundation_stereo_errors(fs_repo, tmp_path):
    repo, run = fs_repo
    with pytest.raises(FormatError, match="cfg.yaml"):
        bad = tmp_path / "lonely.pth"
        bad.write_bytes(b"")
        FoundationStereoDepth(FoundationStereoConfig(checkpoint=str(bad), repo_dir=str(repo)))
    corrupt = tmp_path / "c" / "model.pth"
    corrupt.parent.mkdir()
    corrupt.write_bytes(b"not a checkpoint")
    (corrupt.parent / "cfg.yaml").write_text("vit_size: vits\n")
    with pytest.raises(FormatError, match="not a readable torch checkpoint"):
        FoundationStereoDepth(FoundationStereoConfig(checkpoint=str(corrupt), repo_dir=str(repo)))
    (run / "cfg.yaml").write_text("max_disp: 416\n")
    with pytest.raises(FormatError, match="vit_size"):
        FoundationStereoDepth(FoundationStereoConfig(checkpoint=str(run.parent), repo_dir=str(repo)))
    with pytest.raises(FormatError, match="file not found"):
        FoundationStereoDepth(FoundationStereoConfig(checkpoint=str(tmp_path / "missing.pth")))


def test_foundation_stereo_missing_code_says_how(tmp_path):
    import torch

    p = tmp_path / "m.pth"
    torch.save({"model": {}}, p)
    (tmp_path / "cfg.yaml").write_text("vit_size: vitl\n")
    with pytest.raises(OptionalDependencyError, match="repo_dir"):
        FoundationStereoDepth(FoundationStereoConfig(checkpoint=str(p), model_factory="no_such_pkg.core:FoundationStereo"))
