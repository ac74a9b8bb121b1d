"""ExecutionConfig, JointLimits, WorkspaceBox and driver settings refuse non-finite, negative and
absurd values with a ConfigError that names the field and the accepted range."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pwkit.control import CONFIG_RANGES, ExecutionConfig, JointLimits, WorkspaceBox
from pwkit.errors import ConfigError, PwkitError

FIELDS = sorted(CONFIG_RANGES)


def test_every_numeric_field_has_a_range():
    import dataclasses

    numeric = {f.name for f in dataclasses.fields(ExecutionConfig) if f.type in ("float", float)}
    assert numeric == set(FIELDS)
    ExecutionConfig()  # the defaults are inside


@pytest.mark.parametrize("name", FIELDS)
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, -0.01, -1.0], ids=["nan", "inf", "-inf", "neg", "-1"])
def test_nan_inf_and_negative_refused_naming_the_field_and_range(name, bad):
    with pytest.raises(ConfigError, match=rf"ExecutionConfig\.{name}: expected a finite number with .*{name} <= ") as e:
        ExecutionConfig(**{name: bad})
    assert isinstance(e.value, PwkitError) and repr(bad) in str(e.value)


@pytest.mark.parametrize("name", FIELDS)
def test_absurdly_large_values_refused(name):
    lo, hi, _ = CONFIG_RANGES[name]
    with pytest.raises(ConfigError, match=rf"ExecutionConfig\.{name}"):
        ExecutionConfig(**{name: hi * 10 + 1})
    ExecutionConfig(**{name: hi})  # the top of the range is accepted


@pytest.mark.parametrize("name", FIELDS)
@pytest.mark.parametrize("bad", [True, "0.02", None, [0.01]], ids=["bool", "str", "none", "list"])
def test_non_numbers_refused(name, bad):
    with pytest.raises(ConfigError, match=rf"ExecutionConfig\.{name}: expected a number"):
        ExecutionConfig(**{name: bad})


def test_exclusive_and_inclusive_lower_bounds():
    with pytest.raises(ConfigError, match="velocity_scale"):
        ExecutionConfig(velocity_scale=0.0)
    with pytest.raises(ConfigError, match="max_step_m"):
        ExecutionConfig(max_step_m=0.0)
    with pytest.raises(ConfigError, match=r"0.005 <= ExecutionConfig.position_margin <= 0.3 rad"):
        ExecutionConfig(position_margin=0.0)  # a zero margin would let references touch the hard limits
    assert ExecutionConfig(clip_tolerance=0.0).clip_tolerance == 0.0
    assert ExecutionConfig(min_stream_hz=np.float32(50)).min_stream_hz == 50.0  # numpy numbers become floats
    assert type(ExecutionConfig(min_stream_hz=np.int64(50)).min_stream_hz) is float


def test_workspace_box_and_joint_limits_checked():
    with pytest.raises(ConfigError, match="finite"):
        WorkspaceBox(lower=(0.1, math.nan, 0.0), upper=(0.8, 0.6, 0.8))
    with pytest.raises(ConfigError, match="finite"):
        WorkspaceBox(lower=(0.1, -0.6, 0.0), upper=(0.8, math.inf, 0.8))
    with pytest.raises(ConfigError, match="within 2 m"):
        WorkspaceBox(lower=(0.1, -0.6, 0.0), upper=(50.0, 0.6, 0.8))
    with pytest.raises(ConfigError, match="workspace: expected a WorkspaceBox"):
        ExecutionConfig(workspace=((0, 0, 0), (1, 1, 1)))
    lo, hi, v = (-1.0,) * 7, (1.0,) * 7, (1.0,) * 7
    with pytest.raises(ConfigError, match=r"JointLimits.velocity: expected 7 finite"):
        JointLimits("x", lo, hi, (1.0,) * 6 + (math.nan,))
    with pytest.raises(ConfigError, match=r"JointLimits.velocity: expected 7 values > 0"):
        JointLimits("x", lo, hi, (1.0,) * 6 + (-1.0,))
    with pytest.raises(ConfigError, match=r"JointLimits.acceleration"):
        JointLimits("x", lo, hi, v, acceleration=(0.0,) * 7)
    with pytest.raises(ConfigError, match="lower .* must be below upper"):
        JointLimits("x", hi, lo, v)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -0.1, 0.0, 100.0])
def test_driver_plan_dt_checked(bad):
    from pwkit.control import SimFranka

    with pytest.raises(ConfigError, match=r"plan_dt: expected a finite number with 0 < plan_dt <= 10 s"):
        SimFranka(plan_dt=bad)


def test_backend_settings_checked_without_connecting():
    from pwkit.control import FrankyFranka, SimFranka

    with pytest.raises(ConfigError, match="settle_s"):
        SimFranka(settle_s=math.nan)
    with pytest.raises(ConfigError, match="control_hz"):
        SimFranka(control_hz=math.inf)
    with pytest.raises(ConfigError, match="config: expected a pwkit.control.ExecutionConfig"):
        SimFranka(config={"position_margin": math.nan})
    with pytest.raises(ConfigError, match="stiffness"):
        FrankyFranka("192.0.2.1", stiffness=(600.0,) * 6 + (math.nan,))
    with pytest.raises(ConfigError, match="stiffness"):
        FrankyFranka("192.0.2.1", stiffness=(600.0,) * 6 + (-5.0,))
    with pytest.raises(ConfigError, match="settle_s"):
        FrankyFranka("192.0.2.1", settle_s=-1.0)
