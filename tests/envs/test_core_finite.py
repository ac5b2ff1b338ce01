"""No NaN, ever: 1e6 aircraft-substeps of random and adversarial inputs (all modes).

``scripts/fuzz_finite.py`` runs 1e7 of them.
"""

import pytest

from uav_subsume_env.testing import fuzz_finite


@pytest.mark.parametrize("mode", ["residual", "guidance", "surfaces"])
def test_adversarial_inputs_stay_finite(mode):
    stats = fuzz_finite(mode, 32, 8, 340_000, seed=1)
    assert stats["aircraft_substeps"] >= 340_000
    # the inputs are hard enough to throw aircraft out of the envelope (what used to
    # become NaN), and every such aircraft is reported with that reason
    assert stats["crashes"].get("envelope", 0) > 0, stats
    assert set(stats["crashes"]) <= {"ground", "building", "uav", "envelope"}, stats
