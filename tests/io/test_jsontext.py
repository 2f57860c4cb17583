"""``twsbr_jax.io.jsontext.dumps`` writes the bytes of ``json.dumps(obj, indent=1,
sort_keys=True)``: on every JSON record under ``results/`` (sidecars, manifests, study records),
on generated records of every kind of value, and where the standard encoder refuses or takes a
value of its own kind (its answer, from calling it).

Covers: twsbr_jax.io.jsontext, twsbr_jax.io.provenance, twsbr_jax.io.store
"""

import json
import math
import pathlib
import random

import numpy as np
import pytest

from twsbr_jax.io import jsontext

ROOT = pathlib.Path(__file__).resolve().parents[2]


def standard(obj, allow_nan=True):
    return json.dumps(obj, indent=1, sort_keys=True, allow_nan=allow_nan)


def test_every_record_under_results_is_written_as_the_standard_encoder_writes_it():
    files = sorted((ROOT / "results").rglob("*.json"))
    assert len(files) > 50  # the sidecars, records and manifests of the committed results
    for f in files:
        obj = json.loads(f.read_text())
        assert jsontext.dumps(obj) == standard(obj), f


def _value(rng: random.Random, depth: int):
    nested = ["list", "numbers", "dict"] * 2 if depth < 4 else []
    kinds = ["float", "int", "str", "bool", "none", "nonfinite", *nested]
    kind = rng.choice(kinds)
    if kind == "float":
        return rng.choice([0.0, -0.0, 1e-310, 5e-324, 1e300, 0.1, -2.5, rng.uniform(-1e6, 1e6), rng.gauss(0, 1e-12)])
    if kind == "int":
        return rng.choice([0, -1, 2**70, rng.randint(-10**6, 10**6)])
    if kind == "str":
        return rng.choice(["", "a", 'q"uo\\te', "tab\tnew\nline", "é ü 漢 \U0001f600", "\x00\x1f", "[1, 2]"])
    if kind == "bool":
        return rng.random() < 0.5
    if kind == "none":
        return None
    if kind == "nonfinite":
        return rng.choice([math.inf, -math.inf, math.nan])
    if kind == "numbers":  # a long homogeneous list, the fast path
        n = rng.randint(0, 50)
        if rng.random() < 0.5:
            return [rng.uniform(-1e3, 1e3) for _ in range(n)]
        return [rng.randint(-10**9, 10**9) for _ in range(n)]
    if kind == "list":
        items = [_value(rng, depth + 1) for _ in range(rng.randint(0, 5))]
        return tuple(items) if rng.random() < 0.2 else items
    return {rng.choice(["a", "b", "é", "Z", "_x", "10", "9", ""]) + str(i): _value(rng, depth + 1)
            for i in range(rng.randint(0, 5))}


@pytest.mark.parametrize("seed", range(40))
def test_generated_records(seed):
    obj = _value(random.Random(seed), 0)
    assert jsontext.dumps(obj) == standard(obj)
    try:
        expected = standard(obj, allow_nan=False)
    except ValueError:
        with pytest.raises(ValueError):
            jsontext.dumps(obj, allow_nan=False)
    else:
        assert jsontext.dumps(obj, allow_nan=False) == expected


def test_mixed_lists_and_values_of_other_types():
    for obj in ([1, 2.5, True, None], [True, False], [1.0, math.nan, 2.0], [[1.0, 2.0], [3, 4]], {"k": []},
                {"k": {}}, [], {}, "x", 3, 2.5, None, True, [np.float64(0.1), 2.0], {"a": np.float64(1.5)},
                [[1.0, 2.0], [3.0, 4.0, 5.0]], [[1, 2], [3]], [[1.0], []], [[1.0, math.nan]], [[True], [1]],
                {"m": [[0.5] * 4] * 3, "n": [[[1.0]]]}):
        assert jsontext.dumps(obj) == standard(obj), obj
    for obj in ({1: "a", "b": 2}, {"a": np.int64(3)}, [np.int64(3)], {"a": object()}):
        try:
            expected = standard(obj)
        except TypeError:
            with pytest.raises(TypeError):
                jsontext.dumps(obj)
        else:
            assert jsontext.dumps(obj) == expected, obj
    with pytest.raises(ValueError):
        jsontext.dumps([1.0, math.inf], allow_nan=False)
