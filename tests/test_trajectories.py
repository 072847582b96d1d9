"""Every paper scenario's ``trajectory.npz`` bit for bit against digests stored before the
package was split into floors and the controller into mode groups
(tests/data/paper_trajectories.json): a change that only moves code must not move a sample.

Each file scenario runs in its own mode, and scenario 1 in the two other two-step modes. The
digest is SHA-256 of each array's bytes, with its dtype and shape. If a change is meant to
alter the trajectories, regenerate the file in the same commit and say why.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from lbcs_drake import config
from lbcs_drake.run.simulate import simulate

STORED = json.loads((Path(__file__).parent / "data" / "paper_trajectories.json").read_text())


def digest(array: np.ndarray) -> str:
    array = np.ascontiguousarray(array)
    return f"{hashlib.sha256(array.tobytes()).hexdigest()}:{array.dtype}:{array.shape}"


def test_the_digest_sees_one_ulp():
    a = np.linspace(0.0, 1.0, 7)
    b = a.copy()
    b[3] = np.nextafter(b[3], 2.0)
    assert digest(a) != digest(b) and digest(a) == digest(a.copy())


@pytest.mark.parametrize("key", sorted(STORED))
def test_paper_trajectory_is_unchanged_bit_for_bit(key):
    name, _, mode = key.partition("/")
    scenario = config.load_scenario(name=name, text=f"{{two_step: {mode}}}" if mode else None)
    result = simulate(scenario, name)
    expected = STORED[key]
    assert result.summary["outcome"] == expected["outcome"]
    assert result.summary["steps"] == expected["steps"]
    got = {name: digest(array) for name, array in result.arrays().items()}
    assert sorted(got) == sorted(expected["arrays"])
    changed = [name for name in got if got[name] != expected["arrays"][name]]
    assert not changed, f"{key}: these arrays changed: {changed}"
