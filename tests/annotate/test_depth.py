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
    refine_disparity,
)
from pwkit.errors import ConfigError, FormatError, OptionalDependencyError, ShapeError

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
    with pytest.raises(ConfigError, match="subpixel_window"):
        SGBMConfig(subpixel_window=14)
    with pytest.raises(ConfigError, match="subpixel_iterations"):
        SGBMConfig(subpixel_iterations=-1)


def _shifted_pair(disp: float, *, seed: int = 0, H: int = 120, W: int = 200):
    """A band-limited texture (sums of sinusoids, periods 4-30 px) and the same texture seen at
    a constant sub-pixel disparity: ``left(x) = right(x - disp)``, sampled exactly."""
    rng = np.random.default_rng(seed)
    waves = [(rng.uniform(4, 30), rng.uniform(0, np.pi), rng.uniform(0, 2 * np.pi)) for _ in range(40)]
    y, x = np.mgrid[0:H, 0:W].astype(np.float64)

    def texture(xx):
        return sum(np.sin(2 * np.pi / p * (np.cos(a) * xx + np.sin(a) * y) + ph) for p, a, ph in waves)

    a, b = texture(x), texture(x + disp)
    scale = 40 / np.abs(a).max()
    return tuple(np.clip(128 + scale * v, 0, 255).astype(np.uint8)[..., None].repeat(3, -1) for v in (a, b))


@pytest.mark.parametrize("frac", [0.2, 0.4, 0.6, 0.8])
def test_subpixel_refinement_removes_sgbm_pixel_locking(frac):
    # SGBM's own sub-pixel step pulls towards whole pixels (measured 0.14-0.34 px off here);
    # the Lucas-Kanade refinement (the default) lands within a few hundredths of a pixel
    left, right = _shifted_pair(10 + frac)
    K = np.array([[100.0, 0, 100], [0, 100, 60], [0, 0, 1]])
    raw = SGBMDepth(SGBMConfig(subpixel_window=0, min_depth=0.5)).disparity(left, right, K, 0.12)
    ref = SGBMDepth(SGBMConfig(min_depth=0.5)).disparity(left, right, K, 0.12)
    err_raw = np.abs(raw[:, 40:-20] - (10 + frac))
    err_ref = np.abs(ref[:, 40:-20] - (10 + frac))
    assert np.isfinite(err_ref).mean() > 0.9
    assert np.nanmedian(err_raw) > 0.1
    assert np.nanmedian(err_ref) < 0.05


def test_subpixel_refinement_on_a_slanted_plane():
    # a slanted textured plane: SGBM's whole-pixel locking is a sawtooth along the slant; the
    # refinement (window mean + Lucas-Kanade shift) keeps the slant and removes the sawtooth
    left, right, depth, K = _pair()
    true = K[0, 0] * 0.12 / np.where(depth > 0, depth, np.nan)
    raw = SGBMDepth(SGBMConfig(subpixel_window=0)).disparity(left, right, K, 0.12)
    ref = SGBMDepth().disparity(left, right, K, 0.12)
    e_raw, e_ref = np.abs(raw - true), np.abs(ref - true)
    both = np.isfinite(e_raw) & np.isfinite(e_ref)
    assert both.mean() > 0.5
    assert np.mean(e_ref[both]) < 0.5 * np.mean(e_raw[both])  # measured 0.04 vs 0.125 px
    assert abs(float(np.median(ref[both] - true[both]))) < 0.02


def test_refine_disparity_keeps_invalid_and_checks_shapes():
    left, right = _shifted_pair(10.4)
    d = np.full(left.shape[:2], 10.0, dtype=np.float32)
    d[:5] = np.nan
    out = refine_disparity(left, right, d)
    assert np.isnan(out[:5]).all() and np.isfinite(out[5:]).all()
    assert abs(float(np.median(out[5:, 40:-20])) - 10.4) < 0.05  # 0.4 px off to start: found
    assert np.array_equal(refine_disparity(left, right, d, iterations=0), d, equal_nan=True)
    with pytest.raises(ShapeError, match="disp"):
        refine_disparity(left, right, d[:, :-1])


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
