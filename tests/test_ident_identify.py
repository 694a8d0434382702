"""`identify` (the CLI's library call) on a small simulated record."""

import jax.random as jr
import numpy as np
import pytest
import scipy.signal

from seajax import ident


def test_identify_all_families_on_held_back_block():
    rng = np.random.default_rng(0)
    u = rng.standard_normal(1200)
    y = scipy.signal.lfilter([0, 1.0, 0.5], [1, -1.5, 0.7], u) + 0.02 * rng.standard_normal(1200)
    d = ident.IOData(u, y + 3.0, 0.1)  # an offset: detrend=True handles it
    r = ident.identify(d, key=jr.key(0), models=("ss", "arx", "armax"), max_order=4, orders=(2, 3))
    assert set(r.free_run) == {"ss", "arx", "armax"}
    for fam, c in r.free_run.items():
        assert c.scores.horizon == "free-run" and c.scores.n_scored == 180 - 10
        assert float(c.scores.fit[0]) > 95.0, fam
    assert "arx" in r.table() and r.scores()["arx"]["1-step"]["horizon"] == "1-step"
    with pytest.raises(ValueError, match="`models` must be a non-empty subset"):
        ident.identify(d, key=jr.key(0), models=("gp",))
