"""Reading data never runs code from it (#17): planted pickles in WDS, H5 and check_integrity,
and readers that validate clips (missing members, NaN/inf) with errors naming shard, key, member."""

from __future__ import annotations

import io
import pickle
import tarfile

import numpy as np
import pytest
from test_behavior_and_robot import behavior_clip  # tests/data is on sys.path (rootdir-less layout)

from pwkit.data import (
    check_integrity,
    iter_wds_samples,
    read_clip_h5,
    write_clip_h5,
    write_wds_shards,
)
from pwkit.data._io_wds import encode_sample
from pwkit.data._safe_pickle import safe_dumps, safe_loads
from pwkit.errors import FormatError


class _Planted:
    """Unpickling this creates ``path`` (what an attacker's payload would do, harmlessly)."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


def _evil(marker) -> bytes:
    return pickle.dumps({"table": _Planted(marker)})


def _rewrite_tar(path, replace: dict[str, bytes]) -> None:
    members = []
    with tarfile.open(path) as tar:
        for info in tar.getmembers():
            data = tar.extractfile(info).read()
            for suffix, new in replace.items():
                if info.name.endswith(suffix):
                    data = new
            members.append((info.name, data))
    for suffix, new in replace.items():
        if not any(n.endswith(suffix) for n, _ in members):
            members.append((suffix, new))
    path.chmod(0o644)
    with tarfile.open(path, "w") as tar:
        for name, data in members:
            ti = tarfile.TarInfo(name)
            ti.size = len(data)
            tar.addfile(ti, io.BytesIO(data))


@pytest.mark.parametrize("member", ["camera_0_local_scene_points.pyd", "joint_names.pyd"])
def test_wds_reader_and_integrity_never_unpickle_code(tmp_path, member):
    s = behavior_clip()
    (shard,) = write_wds_shards([s], tmp_path / "wds", warn_small=False)
    marker = tmp_path / "pwned"
    _rewrite_tar(shard, {member: _evil(marker)})
    with pytest.raises(FormatError, match=member.replace(".", r"\.")) as e:
        list(iter_wds_samples(tmp_path / "wds"))
    assert "builtins.open" in str(e.value) or "io.open" in str(e.value)
    assert str(shard) in str(e.value)
    rep = check_integrity(tmp_path / "wds")
    assert not rep.ok and member in rep.reason and rep.file == str(shard)
    with pytest.raises(FormatError, match=member.replace(".", r"\.")):
        rep.raise_if_bad()
    assert not marker.exists()


def test_wds_pkl_member_is_refused_too(tmp_path, synth):
    (shard,) = write_wds_shards([synth], tmp_path, warn_small=False)
    marker = tmp_path / "pwned"
    name = f"{synth['__key__']}.extra.pkl"
    _rewrite_tar(shard, {name: _evil(marker)})
    with pytest.raises(FormatError, match=r"extra\.pkl"):
        list(iter_wds_samples(tmp_path))
    assert not check_integrity(tmp_path).ok
    assert not marker.exists()


def test_h5_reader_and_integrity_never_unpickle_code(tmp_path):
    import h5py

    s = behavior_clip()
    p = write_clip_h5(s, tmp_path / "h5" / "task-0001_episode_00000001.h5")
    marker = tmp_path / "pwned"
    with h5py.File(p, "r+") as f:
        ds = f["0:11"].create_dataset("planted", data=np.void(_evil(marker)))
        ds.attrs["pickled"] = True
    with pytest.raises(FormatError, match="0:11/planted") as e:
        read_clip_h5(p)
    assert str(p) in str(e.value)
    rep = check_integrity(tmp_path / "h5")
    assert not rep.ok and "planted" in rep.reason
    assert not marker.exists()


def test_safe_loader_reads_plain_data_of_every_protocol():
    value = {"a": np.arange(6, dtype=np.float32).reshape(2, 3), "b": [1, 2.5, "x", b"\x00\xff", None, True],
             "c": (np.float64(1.5), np.int8(-3), np.bool_(True)), "d": {1, 2}, "e": frozenset([3]), "f": 1 + 2j,
             "g": np.array(["u", "v"]), "h": np.arange(3).astype(">i4"), "i": bytearray(b"ab")}  # fmt: skip
    for proto in range(2, pickle.HIGHEST_PROTOCOL + 1):
        data = pickle.dumps(value, protocol=proto)
        back = safe_loads(data, where=f"proto {proto}")
        assert back.keys() == value.keys()
        np.testing.assert_array_equal(back["a"], value["a"])
        assert back["b"] == value["b"] and back["d"] == {1, 2} and back["f"] == 1 + 2j
        assert back["c"][0] == 1.5 and back["c"][1].dtype == np.int8
        np.testing.assert_array_equal(back["h"], value["h"])
        assert back["h"].dtype == pickle.loads(data)["h"].dtype  # numpy's own round trip


@pytest.mark.parametrize("payload", [
    pickle.dumps(np.ma.masked_array([1, 2])),  # an ndarray subclass: a class outside the list
    b"\x80\x02c_codecs\nencode\nX\x01\x00\x00\x00xX\x04\x00\x00\x00zlib\x86R.",  # codec other than latin1
    b"\x80\x02cnumpy.core.multiarray\n_reconstruct\nc__builtin__\ndict\nK\x00\x85C\x01b\x87R.",  # not ndarray
    b"cos\nsystem\n(S'true'\ntR.",  # protocol 0 os.system
    b"\x80\x04\x95",  # truncated
])  # fmt: skip
def test_safe_loader_refuses_everything_else(payload):
    with pytest.raises(FormatError, match="shard.tar: member 'x.pyd'"):
        safe_loads(payload, where="shard.tar: member 'x.pyd'")


def test_writers_stop_pickling_where_json_does(tmp_path, synth):
    s = dict(synth, note="hello", level=3)
    members = encode_sample(s)
    assert "note.json" in members and "level.json" in members
    assert not any(k.endswith(".pyd") for k in members)
    # released layout: dicts and lists stay .pyd, written so the data-only reader reads them
    b = behavior_clip()
    m = encode_sample(b)
    assert "joint_names.pyd" in m and "camera_0_local_scene_points.pyd" in m
    assert safe_loads(m["joint_names.pyd"], where="x") == b["joint_names"]
    with pytest.raises(FormatError, match="key 'bad'"):
        encode_sample(dict(synth, bad=[_Planted(tmp_path / "never")]))
    assert not (tmp_path / "never").exists()
    write_wds_shards([s], tmp_path / "wds", warn_small=False)
    (back,) = list(iter_wds_samples(tmp_path / "wds"))
    assert back["note"] == "hello" and back["level"] == 3
    # H5: scalars / strings become JSON datasets, nothing is pickled
    import h5py

    p = write_clip_h5(dict(synth, note="hello", level=3, meta={"a": [1, 2]}), tmp_path / "ep.h5")
    with h5py.File(p) as f:
        g = f[next(iter(f.keys()))]
        assert not any(g[k].attrs.get("pickled", False) for k in g if isinstance(g[k], h5py.Dataset))
    back = read_clip_h5(p)
    assert back["note"] == "hello" and back["level"] == 3


def test_h5_written_by_earlier_pwkit_with_plain_pickles_still_reads(tmp_path, synth):
    import h5py

    p = write_clip_h5(synth, tmp_path / "ep.h5")
    with h5py.File(p, "r+") as f:
        g = f[next(iter(f.keys()))]
        ds = g.create_dataset("legacy", data=np.void(pickle.dumps({"x": np.ones(3), "n": 2})))
        ds.attrs["pickled"] = True
    back = read_clip_h5(p)
    np.testing.assert_array_equal(back["legacy"]["x"], np.ones(3))


def test_committed_samples_read_with_the_safe_readers():
    from pathlib import Path

    root = Path(__file__).resolve().parents[2] / "data" / "samples" / "wds"
    if not root.is_dir():
        pytest.skip("data/samples/wds is absent")
    assert check_integrity(root).ok
    assert sum(1 for _ in iter_wds_samples(root, decode_rgb=False)) > 0


def test_reader_names_shard_key_and_member_of_nonfinite_and_missing(tmp_path, synth):
    bad = dict(synth)
    (shard,) = write_wds_shards([bad], tmp_path / "a", warn_small=False)
    flows = synth["camera_0_scene_flows"].copy()
    flows[3, 7, 1] = np.nan
    buf = io.BytesIO()
    np.save(buf, flows)
    _rewrite_tar(shard, {"camera_0_scene_flows.npy": buf.getvalue()})
    key = synth["__key__"]
    with pytest.raises(FormatError) as e:
        list(iter_wds_samples(tmp_path / "a"))
    msg = str(e.value)
    assert str(shard) in msg and key in msg and f"{key}.camera_0_scene_flows.npy" in msg and "non-finite" in msg
    rep = check_integrity(tmp_path / "a")
    assert not rep.ok and rep.key == key and "non-finite" in rep.reason
    # a missing member
    (shard2,) = write_wds_shards([synth], tmp_path / "b", warn_small=False)
    members = []
    with tarfile.open(shard2) as tar:
        members = [(i.name, tar.extractfile(i).read()) for i in tar.getmembers() if not i.name.endswith("gripper_pose.npy")]
    shard2.chmod(0o644)
    with tarfile.open(shard2, "w") as tar:
        for name, data in members:
            ti = tarfile.TarInfo(name)
            ti.size = len(data)
            tar.addfile(ti, io.BytesIO(data))
    with pytest.raises(FormatError) as e:
        list(iter_wds_samples(tmp_path / "b"))
    msg = str(e.value)
    assert str(shard2) in msg and f"{key}.gripper_pose" in msg and "missing" in msg
    # H5 too
    p = write_clip_h5(synth, tmp_path / "ep.h5")
    import h5py

    with h5py.File(p, "r+") as f:
        ck = next(iter(f.keys()))
        f[ck]["joint_positions"][0, 0] = np.inf
    with pytest.raises(FormatError, match="joint_positions.*non-finite"):
        read_clip_h5(p)


def test_safe_dumps_refuses_what_safe_loads_would():
    with pytest.raises(FormatError, match="where"):
        safe_dumps({"k": object()}, where="where")
