"""Fast checks that the numpy and torch backends load, agree with the reference interpreter, and differentiate."""

import numpy as np
import pytest

import fplc

SPEC = """\
fulfillment a, b, v[3]
let q = a ∧^-2 [b]_0.1
let r = ∨^-1(v) ∧ 0.5
utility = (q ∨^-inf ¬r)^0.5 ∧^0 [a]_-0.5
"""


def _inputs():
    rng = np.random.default_rng(0)
    F = rng.uniform(size=(200, 5))
    F[:10, 0] = 0.0
    F[10:20, 2:] = 1.0
    F[20:30] = 0.0
    F[30:40] = 1.0
    return F


def _reference(spec, F):
    return spec.evaluate({"a": F[:, 0], "b": F[:, 1], "v": F[:, 2:]})


@pytest.mark.parametrize("backend", ["numpy", "torch"])
def test_utility_and_nodes_match_the_reference(backend):
    if backend == "torch":
        torch = pytest.importorskip("torch")
        convert = torch.as_tensor
    else:
        convert = np.asarray
    spec = fplc.loads(SPEC)
    compiled = spec.compile(backend)
    F = _inputs()
    expected = _reference(spec, F)
    np.testing.assert_allclose(np.asarray(compiled.utility(convert(F))), expected["utility"], rtol=1e-12, atol=1e-15)
    for name, value in compiled.nodes(convert(F)).items():
        np.testing.assert_allclose(np.asarray(value), expected[name], rtol=1e-12, atol=1e-15)


def test_torch_gradient_is_finite_at_zeros_and_ones():
    torch = pytest.importorskip("torch")
    compiled = fplc.loads(SPEC).compile("torch")
    F = torch.tensor(_inputs(), requires_grad=True)
    compiled.utility(F).sum().backward()
    assert torch.isfinite(F.grad).all()
    # a = 0 makes [a]_-0.5 = 0, so the geometric mean is 0: the zero rule sends the gradient to a.
    assert (F.grad[:10, 0] > 0).all()
