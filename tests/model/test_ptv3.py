"""PTv3 parity with the official implementation (golden ptv3_tiny.pt) and unit checks."""

from __future__ import annotations

import pytest
import torch
from _model_testutil import assert_close

from pwkit.model._ptv3 import PointTransformerV3, resolve_ptv3_config
from pwkit.model._serialization import ORDERS, encode
from pwkit.model._sparse_conv import Rulebook, submanifold_conv3d


@pytest.fixture(scope="module")
def tiny(load_golden):
    return load_golden("ptv3_tiny.pt")



def test_serialization_codes_match_reference(tiny):
    for name, st in tiny["structure"].items():
        depth = st["serialized_depth"]
        assert int(st["grid_coord"].max() + 1).bit_length() == depth
        for r, order in enumerate(ORDERS):
            code = encode(st["grid_coord"], st["batch"], depth, order)
            assert torch.equal(code, st["serialized_code"][r]), (name, order)


def _reference_codes(x: int, y: int, z: int, depth: int) -> tuple[int, int]:
    """(z-order, Hilbert) code of one voxel, bit by bit in plain Python (Skilling's transpose,
    interleave with x most significant, Gray to binary): the readable definition."""
    morton = 0
    for i in range(depth):
        morton |= ((x >> i) & 1) << (3 * i + 2) | ((y >> i) & 1) << (3 * i + 1) | ((z >> i) & 1) << (3 * i)
    a = [x, y, z]
    for level in range(depth - 1, 0, -1):
        q, low = 1 << level, (1 << level) - 1
        for d in range(3):
            if a[d] & q:
                a[0] ^= low
            else:
                t = (a[0] ^ a[d]) & low
                a[0] ^= t
                a[d] ^= t
    code = 0
    for level in range(depth - 1, -1, -1):
        for d in range(3):
            code = (code << 1) | ((a[d] >> level) & 1)
    out, shift = code, 1
    while shift < 64:
        out ^= out >> shift
        shift <<= 1
    return morton, out


@pytest.mark.parametrize("depth", [1, 2, 3, 5, 9, 12, 16])
def test_serialization_codes_match_the_bitwise_definition(depth):
    g = torch.Generator().manual_seed(depth)
    grid = torch.randint(0, 1 << depth, (300, 3), generator=g)
    if depth <= 3:  # every voxel of the cube
        r = torch.arange(1 << depth)
        grid = torch.cartesian_prod(r, r, r)
    ref = torch.tensor([_reference_codes(*map(int, p), depth) for p in grid])
    assert torch.equal(encode(grid, None, depth, "z"), ref[:, 0])
    assert torch.equal(encode(grid, None, depth, "hilbert"), ref[:, 1])
    if depth <= 3:  # the Hilbert order visits neighbouring voxels one after another
        step = grid[torch.argsort(ref[:, 1])].diff(dim=0).abs().sum(1)
        assert bool((step == 1).all())


def test_rulebook_pairs_follow_the_definition_with_duplicate_voxels():
    """Each upper-half offset pairs point j with the lowest-index point i of the voxel at
    voxel(j) + offset (same sample), listed in j's key order: checked against a dict lookup on
    a dense, duplicate-rich voxel set (the z-run search steps past runs of equal keys)."""
    g = torch.Generator().manual_seed(0)
    idx = torch.cat([torch.randint(0, 3, (1500, 1), generator=g), torch.randint(0, 6, (1500, 3), generator=g)], 1)
    rb = Rulebook(idx)
    assert not rb.unique
    lowest: dict[tuple, int] = {}
    for n, v in enumerate(map(tuple, idx.tolist())):
        lowest.setdefault(v, n)
    offsets = [(a - 1, b - 1, c - 1) for a in range(3) for b in range(3) for c in range(3)]
    key_order = torch.sort(rb._keys, stable=True).indices.tolist()
    for k in range(14, 27):
        want_j, want_i = [], []
        for j in key_order:
            bi, x, y, z = idx[j].tolist()
            dx, dy, dz = offsets[k]
            i = lowest.get((bi, x + dx, y + dy, z + dz))
            if i is not None:
                want_j.append(j)
                want_i.append(i)
        assert rb.pairs[k][0].tolist() == want_j and rb.pairs[k][1].tolist() == want_i, k


def test_duplicate_voxels_serialize_in_input_order():
    # Points sharing a voxel tie in every serialization code. They keep input order, as the
    # release's CUDA sort gives them (stable beyond 32 points), whatever they are batched with.
    from pwkit.model._ptv3 import _Stage

    g = torch.Generator().manual_seed(0)
    grid = torch.randint(0, 12, (3000, 3), generator=g, dtype=torch.int32)  # ~1700 voxels
    batch = torch.zeros(3000, dtype=torch.long)
    alone = _Stage(grid, batch, 1, ORDERS, None)
    code = torch.stack([encode(grid, batch, alone.depth, o) for o in ORDERS])
    assert not torch.equal(torch.argsort(code), torch.argsort(code, stable=True))  # ties exist
    assert torch.equal(alone.order, torch.argsort(code, stable=True))
    rows = torch.arange(len(ORDERS))[:, None]
    assert torch.equal(alone.inverse[rows, alone.order], torch.arange(3000).expand(len(ORDERS), -1))
    # the same sample packed second behind another one: its points keep their order
    pair = _Stage(torch.cat([grid.flip(0), grid]), torch.cat([batch, batch + 1]), 2, ORDERS, None)
    assert torch.equal(pair.order[:, 3000:] - 3000, alone.order)


@pytest.mark.parametrize("case", ["unique_voxels", "duplicate_voxels"])
def test_submconv_matches_spconv_probe(tiny, case):
    p = tiny["spconv_probe"][case]
    rb = Rulebook(p["indices_bxyz"])
    assert rb.unique == (case == "unique_voxels")
    out = submanifold_conv3d(p["features"], rb, p["weight_KRSC"], p["bias"])
    assert_close(out, p["output"], 1e-5, case)


def test_submconv_dense_formula_and_rulebook_agree(tiny):
    p = tiny["spconv_probe"]["unique_voxels"]
    rb = Rulebook(p["indices_bxyz"])
    pairs = submanifold_conv3d(p["features"], rb, p["weight_KRSC"], p["bias"])
    for chunk in (1 << 24, 100):
        dense = submanifold_conv3d(p["features"], rb, p["weight_KRSC"], p["bias"], dense_gather=True,
                                   chunk_elements=chunk)
        assert_close(dense, pairs, 1e-5, f"dense chunk={chunk}")
    # every found neighbour of the dense table is one of the rulebook pairs, and vice versa
    n = rb.num_points
    assert sum(j.numel() for j, _ in rb.pairs.values()) * 2 == int((rb.neighbours < n).sum()) - n


@pytest.mark.parametrize("variant", ["reference_init", "observability_init"])
def test_ptv3_tiny_parity(tiny, variant):
    v = tiny["variants"][variant]
    model = PointTransformerV3(**tiny["config"]).eval()
    model.load_state_dict(v["state_dict"], strict=True)
    with torch.no_grad():
        out = model(tiny["input"], return_stages=True)
    assert_close(out.feat, v["output_feat"], 1e-4, "output_feat")
    for name, feat in v.get("stage_feat", {}).items():
        assert_close(out.stage_feat[name], feat, 1e-4, name)
    for i, stage in enumerate(out.stages):
        ref = tiny["structure"][f"enc{i}"]
        assert torch.equal(stage.grid_coord, ref["grid_coord"])
        assert torch.equal(stage.offset, ref["offset"])
        assert torch.equal(stage.order, ref["serialized_order"])
        assert torch.equal(stage.inverse, ref["serialized_inverse"])
        if i:
            assert torch.equal(stage.pooling_inverse, ref["pooling_inverse"])


def test_patch_layout_matches_reference_padding(tiny):
    """Our (patch, slot) layout is the reference pad/unpad/cu_seqlens scheme in another form."""
    model = PointTransformerV3(**tiny["config"]).eval()
    with torch.no_grad():
        out = model(tiny["input"], return_stages=True)
    for i, stage in enumerate(out.stages):
        ref = tiny["structure"][f"enc{i}"]
        seq, slot, mask = stage.patches(32)
        valid = torch.ones_like(seq, dtype=torch.bool) if mask is None else mask[:, 0, 0]
        assert torch.equal(seq[valid], ref["pad"])  # padded sequence = valid slots, in order
        cu = ref["cu_seqlens"]
        assert seq.shape[0] == cu.numel() - 1
        assert torch.equal(valid.sum(1), torch.diff(cu))
        flat_valid = torch.cumsum(valid.flatten().long(), 0) - 1
        assert torch.equal(flat_valid[slot], ref["unpad"])


def test_shuffle_orders_permutes_and_can_be_turned_off(tiny):
    cfg = dict(tiny["config"], shuffle_orders=True)
    model = PointTransformerV3(**cfg).eval()
    model.load_state_dict(tiny["variants"]["observability_init"]["state_dict"])
    g = torch.Generator().manual_seed(3)
    with torch.no_grad():
        a = model(tiny["input"], generator=g).feat
        model.shuffle_orders = False
        b = model(tiny["input"]).feat
    assert_close(b, tiny["variants"]["observability_init"]["output_feat"], 1e-4)
    assert (a - b).abs().max() > 1e-3


def test_bad_inputs_raise_named_errors(tiny):
    from pwkit.errors import ConfigError, ShapeError

    model = PointTransformerV3(**tiny["config"])
    with pytest.raises(ShapeError, match="coord"):
        model({"coord": torch.zeros(4, 2), "feat": torch.zeros(4, 32), "grid_size": 0.01})
    with pytest.raises(ConfigError, match="unknown arguments"):
        PointTransformerV3(**dict(tiny["config"], bogus=1))


def test_release_presets_resolve():
    cfg = resolve_ptv3_config("small", 128)
    assert cfg["enc_channels"] == [128, 128, 128, 256, 512]
    assert cfg["enc_patch_size"] == [256] * 5
    assert resolve_ptv3_config("large", 256)["dec_channels"][0] == 256
    from pwkit.errors import ConfigError, UnknownNameError

    with pytest.raises(UnknownNameError):
        resolve_ptv3_config("huge", 128)
    with pytest.raises(ConfigError):
        resolve_ptv3_config("small", 256)


@pytest.mark.gpu
def test_ptv3_tiny_parity_on_cuda(tiny):
    torch.backends.cuda.matmul.allow_tf32 = False
    v = tiny["variants"]["observability_init"]
    model = PointTransformerV3(**tiny["config"]).eval().cuda()
    model.load_state_dict(v["state_dict"])
    inp = {k: v_.cuda() for k, v_ in tiny["input"].items()}
    with torch.no_grad():
        out = model(inp).feat.cpu()
    assert_close(out, v["output_feat"], 1e-4, "output_feat (cuda)")


def test_varlen_layout_with_a_stand_in_kernel(tiny, monkeypatch):
    """The flash-attn varlen path's layout, checked on CPU with an exact stand-in kernel."""
    from pwkit.model import _ptv3 as ptv3

    def stand_in(qkv, cu, max_seqlen, dropout_p, softmax_scale):
        out = torch.empty_like(qkv[:, 0])
        for a, b in zip(cu[:-1].tolist(), cu[1:].tolist(), strict=True):
            q, k, v = qkv[a:b].float().permute(1, 2, 0, 3).unbind(0)  # (H, n, D)
            att = torch.softmax(q @ k.transpose(-1, -2) * softmax_scale, -1) @ v
            out[a:b] = att.transpose(0, 1).to(out.dtype)
        return out

    monkeypatch.setattr(ptv3, "_flash_varlen", lambda: stand_in)
    v = tiny["variants"]["observability_init"]
    model = PointTransformerV3(**tiny["config"]).eval()
    model.load_state_dict(v["state_dict"])
    model.set_flash_attn(True)
    with torch.no_grad():
        out = model(tiny["input"], return_stages=True)
        stage = out.stages[0]
        x = torch.randn(stage.grid_coord.shape[0], 32)
        attn = model.enc["enc0"]["block0"].attn
        ref = attn(x, stage, project=False)  # CPU input: the SDPA path (before proj)
        vl = attn._forward_varlen(x, stage).float()
    assert (ref - vl).abs().max() < 0.05  # bf16 qkv, as the release on CUDA
    pad, unpad, cu = stage.varlen(32)
    ref_s = tiny["structure"]["enc0"]
    assert torch.equal(pad, ref_s["pad"]) and torch.equal(unpad, ref_s["unpad"])
    assert torch.equal(cu.long(), ref_s["cu_seqlens"])


def test_inference_chunking_keeps_parity(tiny, monkeypatch):
    """Row chunks, grouped attention patches and pieced conv buffers (the large-batch inference
    paths) give the golden output; forced small here so the tiny input exercises them."""
    from pwkit.model import _ptv3 as ptv3
    from pwkit.model import _sparse_conv

    monkeypatch.setattr(ptv3, "ROW_CHUNK_ELEMENTS", 7 * 128)  # chunks of 7 rows at C = 32 (hidden 128)
    monkeypatch.setattr(ptv3, "ATTN_CHUNK_ELEMENTS", 1)  # one patch per SDPA call
    monkeypatch.setattr(_sparse_conv, "_PIECE_ELEMENTS", 4096)  # pieces of 32-128 pairs
    v = tiny["variants"]["observability_init"]
    model = PointTransformerV3(**tiny["config"]).eval()
    model.load_state_dict(v["state_dict"])
    with torch.no_grad():
        out = model(tiny["input"]).feat
    assert_close(out, v["output_feat"], 1e-4, "chunked inference")
    p = tiny["spconv_probe"]["unique_voxels"]
    rb = Rulebook(p["indices_bxyz"])
    monkeypatch.setattr(_sparse_conv, "_PIECE_ELEMENTS", 0)  # one pair per piece
    with torch.no_grad():
        pieced = submanifold_conv3d(p["features"], rb, p["weight_KRSC"], p["bias"])
    assert_close(pieced, p["output"], 1e-5, "pieced conv")


def test_fused_cpu_kernels_keep_parity(tiny, monkeypatch):
    """The oneDNN-fused block epilogues (proj + residual, fc1 + GELU, fc2 + residual) are used in
    CPU inference, give the golden output, and match the plain modules; training never uses them."""
    from pwkit.model import _fused, runtime_options
    from pwkit.model import _ptv3 as ptv3

    if not _fused._probe():
        pytest.skip("torch.ops.mkldnn._linear_pointwise is not available in this torch build")
    calls = []
    real = ptv3.linear_gelu
    monkeypatch.setattr(ptv3, "linear_gelu", lambda x, lin: calls.append(x.shape) or real(x, lin))
    v = tiny["variants"]["observability_init"]
    model = PointTransformerV3(**tiny["config"]).eval()
    model.load_state_dict(v["state_dict"])
    with torch.no_grad():
        fused = model(tiny["input"]).feat
        n_blocks = sum(isinstance(m, ptv3.Block) for m in model.modules())
        assert len(calls) >= n_blocks  # every block took the fused path (row chunks may add calls)
        assert_close(fused, v["output_feat"], 1e-4, "fused inference")
        with runtime_options.override(fused_cpu=False):
            calls.clear()
            plain = model(tiny["input"]).feat
        assert runtime_options.fused_cpu
    assert not calls
    assert (fused - plain).abs().max() < 1e-5
    model.train()
    calls.clear()
    model(tiny["input"]).feat.sum().backward()  # autograd: the plain modules
    assert not calls
