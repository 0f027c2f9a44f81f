import json
import math

import numpy as np

from optlib.core.jsonable import to_jsonable


def test_numpy_and_non_finite_values_become_plain_json():
    obj = {1: np.float32(0.5), "a": [np.int64(3), float("nan"), np.array([1.0, math.inf])]}
    out = to_jsonable(obj)
    assert out == {"1": 0.5, "a": [3, None, [1.0, None]]}
    json.dumps(out, allow_nan=False)  # strict JSON
