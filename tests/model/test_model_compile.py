"""Opt-in torch.compile path of the PTv3 backbone: same outputs as eager on the tiny model (CPU).

Compiling costs tens of seconds on a cold cache, so the test runs only with PWKIT_TEST_COMPILE=1
(and skips when the inductor C++ toolchain is unavailable).
"""

from __future__ import annotations

import os
import shutil

import pytest
import torch
from _model_testutil import assert_close

from pwkit.model._ptv3 import PointTransformerV3

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(os.environ.get("PWKIT_TEST_COMPILE") != "1",
                       reason="opt-in: set PWKIT_TEST_COMPILE=1 (compiles for ~30-60 s)"),
    pytest.mark.skipif(shutil.which(os.environ.get("CXX", "g++")) is None,
                       reason="inductor needs a C++ compiler"),
]


def test_compiled_blocks_match_eager_and_golden(load_golden, monkeypatch):
    from pwkit.model import _ptv3 as ptv3

    monkeypatch.setattr(ptv3, "ROW_CHUNK_ELEMENTS", 512 * 128)  # the 1800-point input goes through row chunks
    tiny = load_golden("ptv3_tiny.pt")
    v = tiny["variants"]["observability_init"]
    model = PointTransformerV3(**tiny["config"]).eval()
    model.load_state_dict(v["state_dict"])
    with torch.no_grad():
        eager = model(tiny["input"]).feat
        model.compile_blocks()
        try:
            compiled = model(tiny["input"]).feat
            again = model(tiny["input"]).feat  # cached graphs, no recompilation needed
        except Exception as e:  # toolchain problems surface at the first call
            if "CppCompileError" in type(e).__name__ or "InductorError" in type(e).__name__:
                pytest.skip(f"inductor toolchain unavailable: {e}")
            raise
        model.compile_blocks(False)
        back = model(tiny["input"]).feat
    assert_close(compiled, eager, 1e-5, "compiled vs eager")
    assert_close(again, compiled, 1e-6, "second compiled call")
    assert_close(compiled, v["output_feat"], 1e-4, "compiled vs golden")
    assert torch.equal(back, eager)
