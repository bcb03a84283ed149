"""``reset(options=...)`` of the PettingZoo environments: no options, said clearly."""

from __future__ import annotations

import numpy as np
import pytest

import agvmarl
from agvmarl.errors import ConfigError


@pytest.mark.parametrize("make", [agvmarl.parallel_env, agvmarl.env], ids=["parallel", "aec"])
def test_a_warehouse_option_at_reset_is_refused_and_other_keys_are_ignored(make) -> None:
    e = make("small", seed=0, max_steps=20)
    with pytest.raises(ConfigError, match="cannot change warehouse option.*max_steps.*construct"):
        e.reset(options={"max_steps": 100})
    e.reset(seed=3, options={"colour": "red"})  # as PettingZoo's API test does: no effect
    first = e.unwrapped.core.observations().copy()
    e.reset(seed=3)
    np.testing.assert_array_equal(e.unwrapped.core.observations(), first)
