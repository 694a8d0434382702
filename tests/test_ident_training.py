"""The pieces the identifiers share: the early-stopping record and the integer checks."""

import jax.numpy as jnp
import numpy as np
import pytest

from seajax.ident._checks import is_int, require_ints
from seajax.ident._early_stopping import STOP_CODES, EarlyStopping


def _run(vals, *, patience, use_val=True):
    """Feed validation values `vals` (params: the epoch number) until the record stops."""
    es = EarlyStopping.start(jnp.asarray(-1.0), len(vals), jnp.float64)
    for i, v in enumerate(vals):
        if not bool(es.running(len(vals))):
            break
        es = es.record(jnp.asarray(float(i + 1)), 10.0 * v, v, patience=patience, use_val=use_val)
    return es.finish()


def test_keeps_the_best_and_stops_after_patience():
    vals = [3.0, 2.0, 2.5, 2.6, 1.0, 1.5, 1.6, 1.7, 0.5]
    es = _run(vals, patience=3)
    assert int(es.epoch) == 8  # epochs 6, 7, 8 without a new best: stop before the 0.5
    assert int(es.best_epoch) == 5 and float(es.best) == 5.0 and float(es.best_val) == 1.0
    assert STOP_CODES[int(es.code)] == "validation"
    np.testing.assert_array_equal(np.asarray(es.val)[:8], vals[:8])
    np.testing.assert_array_equal(np.asarray(es.train)[:8], 10.0 * np.asarray(vals[:8]))
    assert np.all(np.isnan(np.asarray(es.val)[8:]))
    fields = {k: int(v) for k, v in es.result_fields().items()}
    assert fields == {"epochs_run": 8, "best_epoch": 5, "stop_code": 1}


def test_without_validation_it_runs_every_epoch():
    es = _run([3.0, 2.0, 2.5, 2.6, 2.7, 2.8], patience=2, use_val=False)
    assert int(es.epoch) == 6 and STOP_CODES[int(es.code)] == "max_epochs"
    assert int(es.best_epoch) == 2  # the best is still tracked


def test_stop_codes_of_the_loop():
    es = EarlyStopping.start(jnp.zeros(2), 5, jnp.float64)
    es = es.record(jnp.ones(2), 1.0, 1.0, patience=3, use_val=True)
    assert bool(es.running(5))
    es = es.stop(jnp.asarray(False), 2).stop(jnp.asarray(True), 3)
    assert not bool(es.running(5)) and STOP_CODES[int(es.finish().code)] == "min_grad"
    np.testing.assert_array_equal(np.asarray(es.best), [1.0, 1.0])


def test_integer_checks():
    assert is_int(3, 1) and is_int(np.int64(1), 1) and not is_int(True, 0)
    assert not is_int(2.0, 1) and not is_int(0, 1)
    require_ints(("a", 1, 1), ("b", 0, 0))
    with pytest.raises(ValueError, match=r"`b` must be an int >= 1; got 0"):
        require_ints(("a", 1, 1), ("b", 0, 1), ("c", -1, 0))
    with pytest.raises(ValueError, match=r"`n` must be an int >= 2; got True"):
        require_ints(("n", True, 2))
