"""``pwkit.load_model``: the one public way to get a PointWorld world model ready for inference.

It sits above ``pwkit.model`` and ``pwkit.train`` (a named model may come from a training preset);
torch loads only when it is called.
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING, Any

from pwkit.errors import ConfigError

if TYPE_CHECKING:
    import torch

    from pwkit.model._api import WorldModel

#: Names :func:`load_model` accepts instead of a file, with what each gives.
MODEL_NAMES = {
    "random-tiny": "a randomly initialised tiny PointWorld model (the 'tiny' training preset, domain "
                   "'droid', torch.manual_seed(0)) for wiring checks; its predictions mean nothing",
}


def load_model(path_or_name: str | os.PathLike, *, device: str | torch.device = "cpu", compile: bool = False,
               **kwargs: Any) -> WorldModel:
    """Load a PointWorld model as a :class:`pwkit.model.WorldModel` (eval mode, on ``device``).

    Args:
        path_or_name: a checkpoint file: the release's ``model-best.pt`` / ``model-last.pt``
            layout (what ``pwkit train`` writes) or a slim ``.safetensors`` (``pwkit convert``);
            or a name from :data:`MODEL_NAMES` (``"random-tiny"``).
        device: torch device of the model.
        compile: ``torch.compile`` the backbone's dense parts
            (:meth:`PointWorldModel.compile_backbone`; the first prediction compiles).
        **kwargs: :class:`WorldModel` options (``embodiment``, ``domain``, ``num_robot_points``,
            ``seed``, ``dtype``, ``workers_backend`` "process" or "thread"). From a file,
            ``num_robot_points`` defaults to the checkpoint's ``max_robot_points`` (the release:
            500), so the gripper is sampled as in training.

    Returns:
        The world model. Its ``contract`` holds the checkpoint's ``model_contract``,
        ``data_contract`` and saved training ``args`` (a dict; empty for slim files); its
        ``model`` is the underlying :class:`PointWorldModel` (eval mode, float32).

    Raises:
        ConfigError: ``path_or_name`` is neither a known name nor an existing file.
        FormatError: the file is not a loadable PointWorld checkpoint.
    """
    import torch

    from pwkit.model._api import WorldModel

    name = os.fspath(path_or_name)
    if name == "random-tiny":
        from pwkit.train._presets import PRESETS, make_model

        torch.manual_seed(0)
        model = make_model("tiny", ["droid"], shuffle_orders=False)
        if compile:
            model.compile_backbone()
        contract = {"model_contract": {"max_scene_points": PRESETS["tiny"].max_scene_points}}
        return WorldModel(model, device=device, contract=contract, **kwargs)
    if not os.path.isfile(name):
        raise ConfigError(f"load_model: {name!r} is neither an existing checkpoint file nor a model name; "
                          f"names: {sorted(MODEL_NAMES)!r}")
    from pwkit.model import checkpoint

    ck = checkpoint.load(name)
    model = ck.build_model(device=device)
    if compile:
        model.compile_backbone()
    contract = {"model_contract": ck.model_contract, "data_contract": ck.data_contract, "args": dict(ck.args)}
    kwargs.setdefault("num_robot_points", int(ck.model_contract.get("max_robot_points", 500)))
    return WorldModel(model, device=device, contract=contract, **kwargs)


__all__ = ["MODEL_NAMES", "load_model"]
