"""The optional spconv adapter of the xCPE sparse conv: same numbers as the PyTorch path.

Skips when spconv is not installed (it is an optional extra, ``pip install pwkit[fast]``).
"""

from __future__ import annotations

import pytest
import torch
from _model_testutil import assert_close

from pwkit.model import RuntimeOptions, _sparse_conv, runtime_options
from pwkit.model._sparse_conv import (
    Rulebook,
    spconv_available,
    submanifold_conv3d,
)


def test_backend_choice_without_spconv_needs_no_spconv():
    from pwkit.errors import ConfigError

    with pytest.raises(ConfigError, match="'auto', 'torch' or 'spconv'"):
        runtime_options.update(conv_backend="fastest")
    assert runtime_options.conv_backend == "auto"
    assert not _sparse_conv._use_spconv(torch.zeros(1, 1))  # CPU "auto" is the PyTorch path
    with runtime_options.override(conv_backend="torch"):
        assert not _sparse_conv._use_spconv(torch.zeros(1, 1))
    assert runtime_options.conv_backend == "auto"


def test_runtime_options_from_env_and_override():
    from pwkit.errors import ConfigError

    assert RuntimeOptions.from_env({}) == RuntimeOptions()
    env = RuntimeOptions.from_env({"PWKIT_CONV_BACKEND": "torch", "PWKIT_FUSED_CPU": "0"})
    assert (env.conv_backend, env.fused_cpu) == ("torch", False)
    with pytest.raises(ConfigError, match="PWKIT_CONV_BACKEND"):
        RuntimeOptions.from_env({"PWKIT_CONV_BACKEND": "fast"})
    opts = RuntimeOptions()
    with pytest.raises(RuntimeError), opts.override(reference_attention=True, reference_conv=True):
        assert opts.reference_path
        raise RuntimeError
    assert not opts.reference_path  # restored after the exception
    with pytest.raises(ConfigError, match="unknown"):
        opts.update(reference=True)
    with pytest.raises(ConfigError, match="True or False"):
        opts.update(fused_cpu=1)


needs_spconv = pytest.mark.skipif(not spconv_available(), reason="spconv not installed")


@needs_spconv
@pytest.mark.parametrize("case", ["unique_voxels", "duplicate_voxels"])
def test_spconv_adapter_matches_probe(load_golden, case):
    p = load_golden("ptv3_tiny.pt")["spconv_probe"][case]
    rb = Rulebook(p["indices_bxyz"])
    with torch.no_grad():
        ours = submanifold_conv3d(p["features"], rb, p["weight_KRSC"], p["bias"])
        sp = _sparse_conv.spconv_submanifold_conv3d(p["features"], rb, p["weight_KRSC"], p["bias"])
        again = _sparse_conv.spconv_submanifold_conv3d(p["features"], rb, p["weight_KRSC"], p["bias"])
    assert_close(sp, p["output"], 1e-5, case)
    assert_close(sp, ours, 1e-5, case)
    assert torch.equal(again, sp)  # cached indice pairs give the same result


@needs_spconv
def test_tiny_ptv3_parity_through_spconv(load_golden, monkeypatch):
    from pwkit.model._ptv3 import PointTransformerV3

    tiny = load_golden("ptv3_tiny.pt")
    v = tiny["variants"]["observability_init"]
    model = PointTransformerV3(**tiny["config"]).eval()
    model.load_state_dict(v["state_dict"])
    with runtime_options.override(conv_backend="spconv"), torch.no_grad():
        out = model(tiny["input"]).feat
    assert_close(out, v["output_feat"], 1e-4, "output_feat via spconv")
    assert set(model.state_dict()) == set(v["state_dict"])  # the adapter adds no state
