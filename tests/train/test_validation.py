"""Values are checked, never replaced (#17): CLI options out of range are errors (not the
preset's defaults), evaluation of zero batches fails, non-finite metric values are counted."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))
from _tiny import TinyWorldModel, make_batch  # noqa: E402

from pwkit.errors import ConfigError  # noqa: E402
from pwkit.train import evaluate  # noqa: E402
from pwkit.train._metrics import EvalAccumulator  # noqa: E402
from pwkit.train._trainer import TrainConfig  # noqa: E402


@pytest.mark.parametrize("bad", [
    ["--steps", "0"], ["--steps", "-5"], ["--batch-size", "0"], ["--lr", "0"], ["--lr", "nan"], ["--lr", "inf"],
    ["--max-scene-points", "0"], ["--threads", "0"], ["--eval-batches", "0"], ["--log-every", "0"],
    ["--save-every", "-1"], ["--warmup", "-1"], ["--weight-decay", "-0.1"], ["--grad-clip", "nan"],
    ["--mix", "1", "2"], ["--mix", "0"], ["--max-samples", "0"],
])  # fmt: skip
def test_train_rejects_out_of_range_values(tmp_path, capsys, bad):
    from pwkit.cli import main

    rc = main(["train", "--data", str(tmp_path / "nowhere"), "--out", str(tmp_path / "run"), *bad])
    err = capsys.readouterr().err
    assert rc == 1 and err.startswith("pwkit train: error: ") and bad[0] in err, err
    assert not (tmp_path / "run").exists()  # rejected before anything ran


def test_given_values_are_never_replaced_by_defaults():
    from pwkit.cli._options import given_or

    assert given_or(0, 100000) == 0 and given_or(0.0, 1e-4) == 0.0 and given_or(None, 7) == 7


@pytest.mark.parametrize("bad", [["--batch-size", "0"], ["--max-batches", "0"], ["--max-scene-points", "0"],
                                 ["--rigid-radius", "0"], ["--threads", "0"]])
def test_eval_rejects_out_of_range_values(tmp_path, capsys, bad):
    from pwkit.cli import main

    rc = main(["eval", "--checkpoint", "x.pt", "--data", str(tmp_path), "--out", str(tmp_path / "e"), *bad])
    err = capsys.readouterr().err
    assert rc == 1 and err.startswith("pwkit eval: error: ") and bad[0] in err, err


@pytest.mark.parametrize("field,value", [("lr", float("inf")), ("grad_clip", float("nan")), ("save_every", -1),
                                         ("eval_every", -2), ("max_steps", 0)])
def test_train_config_validates(field, value):
    with pytest.raises(ConfigError, match=field):
        TrainConfig(**{field: value})


def _eval(model, batches, **kw):
    return evaluate(lambda b: model(b, training=False), batches, split="test", domains=model.domains,
                    norm_mean=model.norm_stats_per_step_mean, norm_var=model.norm_stats_per_step_var, **kw)


def test_evaluate_fails_on_zero_batches():
    model = TinyWorldModel()
    with pytest.raises(ConfigError, match="no batches"):
        _eval(model, [])
    with pytest.raises(ConfigError, match="max_batches"):
        _eval(model, [make_batch()], max_batches=0)


def test_nonfinite_values_are_counted_not_hidden():
    acc = EvalAccumulator("test", ["droid"])
    acc.update({"l2_moved/mean": 0.5, "l2/mean": float("nan"), "never/mean": float("inf")}, ["droid"])
    acc.update({"l2_moved/mean": float("nan"), "l2/mean": 0.25, "never/mean": float("nan")}, ["droid"])
    r = acc.result()
    assert r["full_eval/test/l2_moved/mean"] == 0.5 and r["full_eval/test/l2_moved/nonfinite"] == 1
    assert r["full_eval/test/l2_moved/count"] == 1
    assert r["full_eval/test/never/count"] == 0 and r["full_eval/test/never/nonfinite"] == 2
    assert r["full_eval/test/never/mean"] != r["full_eval/test/never/mean"]  # NaN, never a made-up number
    assert r["full_eval/test/_meta/nonfinite_values"] == 4
    ok = EvalAccumulator("test", ["droid"])
    ok.update({"l2/mean": 1.0}, ["droid"])
    assert ok.result()["full_eval/test/_meta/nonfinite_values"] == 0
    assert not any(k.endswith("/nonfinite") for k in ok.result())


def test_evaluate_counts_a_model_that_outputs_nan():
    model = TinyWorldModel()

    def nan_model(b):
        out = dict(model(b, training=False))
        out["pred"] = torch.full_like(out["pred"], float("nan"))
        return out

    res = evaluate(nan_model, [make_batch(seed=0), make_batch(seed=1)], split="test", domains=model.domains,
                   norm_mean=model.norm_stats_per_step_mean, norm_var=model.norm_stats_per_step_var, baselines=True)
    assert res["full_eval/test/_meta/nonfinite_values"] > 0
    assert res["baseline_zero/test/_meta/nonfinite_values"] == 0
