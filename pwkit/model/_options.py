"""The model's runtime options: one object instead of module switches.

:data:`runtime_options` is the one live :class:`RuntimeOptions` that the PTv3 backbone reads at
every forward. It starts from the environment (``PWKIT_CONV_BACKEND``, ``PWKIT_FUSED_CPU``) when
pwkit.model is first used; change it with :meth:`RuntimeOptions.update`, or for a block of code
with :meth:`RuntimeOptions.override` (benchmarks use that for their reference-path baseline).
None of the options changes the model's parameters or state dict. Torch-free.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Literal

from pwkit.errors import ConfigError

ConvBackend = Literal["auto", "torch", "spconv"]
CONV_BACKENDS = ("auto", "torch", "spconv")


@dataclass
class RuntimeOptions:
    """How the model computes (never what it computes, beyond float rounding)."""

    conv_backend: ConvBackend = "auto"
    """xCPE sparse conv: "auto" (spconv on CUDA when installed, else PyTorch), "torch" or
    "spconv" (needs the spconv package). Environment: ``PWKIT_CONV_BACKEND``."""
    fused_cpu: bool = True
    """Fused oneDNN Linear + GELU / + residual kernels for CPU float32 inference, where they
    work. Environment: ``PWKIT_FUSED_CPU=0`` turns them off."""
    reference_attention: bool = False
    """Per-patch attention loops as the reference implementation writes them (slow; the
    benchmarks' baseline)."""
    reference_conv: bool = False
    """Dense-gather sparse conv as the reference implementation (slow; the benchmarks' baseline).
    Also keeps the PyTorch conv whatever ``conv_backend`` says."""

    def __post_init__(self) -> None:
        self._check(dataclasses.asdict(self))

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None) -> RuntimeOptions:
        """The options the environment asks for (``os.environ`` by default), else the defaults."""
        env = os.environ if environ is None else environ
        return cls(conv_backend=env.get("PWKIT_CONV_BACKEND", "auto"),  # type: ignore[arg-type]
                   fused_cpu=env.get("PWKIT_FUSED_CPU", "1") != "0")

    @staticmethod
    def _check(values: Mapping[str, object]) -> None:
        names = {f.name for f in dataclasses.fields(RuntimeOptions)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise ConfigError(f"runtime option {unknown[0]!r} is unknown; choose from {sorted(names)!r}")
        backend = values.get("conv_backend", "auto")
        if backend not in CONV_BACKENDS:
            raise ConfigError(f"conv_backend {backend!r}: choose 'auto', 'torch' or 'spconv' "
                              "(PWKIT_CONV_BACKEND sets it from the environment)")
        for k in ("fused_cpu", "reference_attention", "reference_conv"):
            if k in values and not isinstance(values[k], bool):
                raise ConfigError(f"runtime option {k}={values[k]!r}: expected True or False")

    def update(self, **changes: object) -> None:
        """Set options in place (checked first; nothing changes when one is bad).

        Raises:
            ConfigError: an unknown option or a bad value.
            OptionalDependencyError: ``conv_backend="spconv"`` without spconv installed.
        """
        self._check(changes)
        if changes.get("conv_backend") == "spconv":
            from pwkit.model._sparse_conv import spconv_available

            if not spconv_available():
                from pwkit.errors import OptionalDependencyError

                raise OptionalDependencyError("conv backend 'spconv' needs the spconv package "
                                              "(pip install spconv, or spconv-cu12x on CUDA)")
        for k, v in changes.items():
            setattr(self, k, v)

    @contextlib.contextmanager
    def override(self, **changes: object) -> Iterator[RuntimeOptions]:
        """Change options inside a ``with`` block; the previous values come back after it, also on
        an exception. Same checks as :meth:`update`."""
        old = {k: getattr(self, k) for k in changes}
        self.update(**changes)
        try:
            yield self
        finally:
            for k, v in old.items():
                setattr(self, k, v)

    @property
    def reference_path(self) -> bool:
        """Whether any reference (slow) code path is on."""
        return self.reference_attention or self.reference_conv


#: The live options every model in this process reads.
runtime_options = RuntimeOptions.from_env()

__all__ = ["CONV_BACKENDS", "RuntimeOptions", "runtime_options"]
