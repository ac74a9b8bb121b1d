"""`pwkit samples` loses nothing (#17): no deletion of folders or files it did not write,
temp-then-swap, MANIFEST.json (sizes + SHA-256) last, `--check` telling finished from not.

The simulator is replaced by synthetic clips (`pwkit.data.synthetic_clip`), so these run in
seconds; what is tested is the writing of the folder."""

from __future__ import annotations

import json

import pytest

from pwkit import cli
from pwkit.errors import ConfigError

pytestmark = pytest.mark.filterwarnings("ignore:.*under 1 MiB")


@pytest.fixture()
def fast_clips(monkeypatch):
    from pwkit.data import synthetic_clip
    from pwkit.sim import _samples

    def clips(n, *, seed, config, log=None):
        for i in range(n):
            yield ("test" if i % 4 == 3 else "train"), synthetic_clip(key=f"ep{seed}x{i}-{i}:{i + 11}",
                                                                      points_per_camera=20, rng=seed * 100 + i)

    monkeypatch.setattr(_samples, "generate_clips", clips)
    return _samples


def _gen(out, *extra):
    return cli.main(["samples", "--out", str(out), "--episodes", "0", "--clips", "4", "--quiet", *extra])


def test_manifest_lists_every_file_and_check_passes(fast_clips, tmp_path, capsys):
    out = tmp_path / "s"
    assert _gen(out) == 0
    m = json.loads((out / "MANIFEST.json").read_text())
    files = {p.relative_to(out).as_posix() for p in (out / "wds").rglob("*") if p.is_file()}
    assert set(m["files"]) == files and files
    assert all(len(v["sha256"]) == 64 and v["bytes"] > 0 for v in m["files"].values())
    assert not list(out.glob(".pwkit-samples-*"))
    assert cli.main(["samples", "--check", str(out), "--quiet"]) == 0
    # a changed, a missing and an extra file are each told apart from a finished set
    shard = out / m["shards"]["train"][0]
    data = shard.read_bytes()
    shard.chmod(0o644)
    shard.write_bytes(data[:-1] + bytes([data[-1] ^ 1]))
    assert cli.main(["samples", "--check", str(out)]) == 1
    assert "sha256" in capsys.readouterr().err
    shard.unlink()
    assert "missing" in fast_clips.check_samples(out)[0]
    (out / "wds" / "mine.txt").write_text("user notes")
    assert any("not listed" in p for p in fast_clips.check_samples(out))


def test_user_files_and_foreign_folders_are_never_deleted(fast_clips, tmp_path, capsys):
    out = tmp_path / "s"
    (out / "droid").mkdir(parents=True)
    (out / "droid" / "my_episode.txt").write_text("precious")
    (out / "README.md").write_text("mine")
    assert _gen(out) == 1  # droid/ without a manifest: not ours
    err = capsys.readouterr().err
    assert err.startswith("pwkit samples: error:") and "--force" in err
    assert (out / "droid" / "my_episode.txt").read_text() == "precious"
    assert not (out / "MANIFEST.json").exists() and not (out / "wds").exists()
    (out / "droid" / "my_episode.txt").unlink()
    (out / "droid").rmdir()
    assert _gen(out) == 0
    # a file added inside a generated folder blocks the next run; checkpoints/ and README.md stay
    (out / "checkpoints").mkdir()
    (out / "checkpoints" / "model.pt").write_bytes(b"weights")
    (out / "wds" / "train" / "extra.tar").write_bytes(b"user shard")
    assert _gen(out) == 1
    assert "extra.tar" in capsys.readouterr().err
    assert (out / "wds" / "train" / "extra.tar").read_bytes() == b"user shard"
    assert _gen(out, "--force") == 0
    assert not (out / "wds" / "train" / "extra.tar").exists()
    assert (out / "checkpoints" / "model.pt").read_bytes() == b"weights"
    assert (out / "README.md").read_text() == "mine"
    # files the manifest lists may be replaced even when changed (make lab regenerates them)
    m = json.loads((out / "MANIFEST.json").read_text())
    shard = out / m["shards"]["train"][0]
    shard.chmod(0o644)
    shard.write_bytes(b"corrupt")
    assert cli.main(["samples", "--check", str(out), "--quiet"]) == 1
    assert _gen(out) == 0
    assert cli.main(["samples", "--check", str(out), "--quiet"]) == 0


def test_killed_run_keeps_the_old_set_or_is_told_apart(fast_clips, tmp_path, monkeypatch):
    out = tmp_path / "s"
    assert _gen(out) == 0
    before = (out / "MANIFEST.json").read_text()

    def killed(n, *, seed, config, log=None):
        yield "train", __import__("pwkit.data", fromlist=["x"]).synthetic_clip(key="k-0:11", points_per_camera=20)
        raise KeyboardInterrupt

    monkeypatch.setattr(fast_clips, "generate_clips", killed)
    assert cli.main(["samples", "--out", str(out), "--episodes", "0", "--clips", "4", "--seed", "5", "--quiet"]) == 130
    assert (out / "MANIFEST.json").read_text() == before  # killed while generating: old set intact
    assert fast_clips.check_samples(out) == [] and not list(out.glob(".pwkit-samples-*"))
    monkeypatch.undo()


def test_killed_during_the_swap_has_no_manifest_and_recovers(fast_clips, tmp_path, monkeypatch):
    import os

    out = tmp_path / "s"
    assert _gen(out) == 0
    from pathlib import Path

    real = os.replace

    def dies(a, b):
        a = Path(a)
        if a.name == "wds" and a.parent.name.startswith(".pwkit-samples-new-"):
            raise KeyboardInterrupt  # old manifest and old wds/ moved away, new wds/ not yet in
        return real(a, b)

    monkeypatch.setattr(fast_clips.os, "replace", dies)
    assert _gen(out, "--seed", "2") == 130
    monkeypatch.setattr(fast_clips.os, "replace", real)
    assert not (out / "MANIFEST.json").exists()
    problems = fast_clips.check_samples(out)
    assert problems and "MANIFEST.json" in problems[0]
    assert cli.main(["samples", "--check", str(out), "--quiet"]) == 1
    assert _gen(out) == 0  # the leftovers are its own: no --force needed
    assert fast_clips.check_samples(out) == [] and not list(out.glob(".pwkit-samples-*"))


def test_committed_legacy_manifest_passes_the_check():
    from pathlib import Path

    from pwkit.sim._samples import check_samples

    root = Path(__file__).resolve().parents[2] / "data" / "samples"
    if not (root / "MANIFEST.json").is_file():
        pytest.skip("data/samples is absent")
    assert check_samples(root) == []


def test_check_and_out_are_exclusive(capsys):
    assert cli.main(["samples"]) == 1
    assert "exactly one of --out" in capsys.readouterr().err
    with pytest.raises(ConfigError):
        from pwkit.cli import samples

        samples.run(type("A", (), {"out": "a", "check": "b"})())
