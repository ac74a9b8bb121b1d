"""SVO adapter: without the ZED SDK it says what to install (the SDK itself cannot run here)."""

from __future__ import annotations

import importlib.util

import pytest

from pwkit.errors import ConfigError


@pytest.mark.skipif(
    importlib.util.find_spec("pyzed") is not None, reason="the ZED SDK is installed"
)
def test_without_the_sdk_the_error_names_what_to_install(tmp_path):
    from pwkit.data import iter_svo, svo_calibration

    with pytest.raises(ConfigError, match="ZED SDK.*pyzed.*get_python_api.py"):
        svo_calibration(tmp_path / "x.svo")
    with pytest.raises(ConfigError, match="stereolabs.com"):
        next(iter_svo(tmp_path / "x.svo"))
