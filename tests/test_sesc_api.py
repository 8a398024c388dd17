"""The convenience methods of sesc.Sesc: one pass for the CoM and its Jacobian, fresh copies,
a Data per thread (thread-safe), the same errors as the free functions."""

from __future__ import annotations

import pickle
import sys
import threading
import weakref

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import sesc
from sesc import reference
from sesc.urdfgen import random_tree


def _model(seed: int, n_links: int = 12, types=("revolute", "continuous", "prismatic", "fixed")):
    text, _ = random_tree(np.random.default_rng(seed), n_links=n_links, types=types)
    return sesc.Sesc(sesc.KinematicTree.from_urdf_string(text))


def _q(rng, model, n=None):
    shape = (model.nq,) if n is None else (n, model.nq)
    return rng.uniform(-np.pi, np.pi, size=shape)


def test_com_and_jacobian_is_one_pass_of_both():
    model = _model(61)
    rng = np.random.default_rng(61)
    for _ in range(5):
        q = _q(rng, model)
        c, jac = model.com_and_jacobian(q)
        np.testing.assert_allclose(c, reference.com(model, q), atol=1e-12)
        np.testing.assert_allclose(jac, reference.com_jacobian(model, q), atol=1e-12)
        np.testing.assert_array_equal(c, model.com(q))
        np.testing.assert_array_equal(jac, model.com_jacobian(q))
    a0 = Rotation.random(random_state=7).as_matrix()
    c, jac = model.com_and_jacobian(q, base_rotation=a0)
    np.testing.assert_allclose(c, a0 @ reference.com(model, q), atol=1e-12)
    np.testing.assert_allclose(jac, a0 @ reference.com_jacobian(model, q), atol=1e-12)
    qs = _q(rng, model, 5)
    cb, jb = model.com_and_jacobian(qs)
    assert cb.shape == (5, 3) and jb.shape == (5, 3, model.nq)
    for i in range(5):
        np.testing.assert_allclose(cb[i], reference.com(model, qs[i]), atol=1e-12)
        np.testing.assert_allclose(jb[i], reference.com_jacobian(model, qs[i]), atol=1e-12)


def test_methods_return_fresh_arrays_that_later_calls_leave_alone():
    model = _model(62)
    rng = np.random.default_rng(62)
    q1, q2 = _q(rng, model), _q(rng, model)
    c1, j1 = model.com_and_jacobian(q1)
    c1b, j1b = model.com(q1), model.com_jacobian(q1)
    keep = c1.copy(), j1.copy(), c1b.copy(), j1b.copy()
    for _ in range(3):  # the rings turn over: held arrays are never handed out again
        model.com_and_jacobian(q2)
        model.com(q2)
        model.com_jacobian(q2)
    for got, want in zip((c1, j1, c1b, j1b), keep, strict=True):
        np.testing.assert_array_equal(got, want)
    assert not np.shares_memory(c1, j1) and not np.shares_memory(c1, c1b)
    c1[:] = 99.0  # writing into a result changes nothing inside the model
    np.testing.assert_allclose(model.com(q1), keep[0])


@pytest.mark.parametrize("method", ["com", "com_jacobian", "com_and_jacobian"])
def test_a_view_or_one_of_the_pair_keeps_a_result_alive(method):
    """Reuse needs every reference gone: views, one half of the pair, a list of results."""
    model = _model(66)
    rng = np.random.default_rng(66)
    qs = _q(rng, model, 6)
    fn = getattr(model, method)
    want = [fn(q) for q in qs]  # a list of results: all distinct, all right
    want = [tuple(w.copy() for w in x) if isinstance(x, tuple) else x.copy() for x in want]
    first = fn(qs[0])
    held = first[1] if method == "com_and_jacobian" else first
    view = held[..., :2]  # only a view survives
    del first, held
    half = fn(qs[1])[0] if method == "com_and_jacobian" else None  # the CoM alone is kept
    for _ in range(4):
        fn(qs[2])
    ref0 = want[0][1] if method == "com_and_jacobian" else want[0]
    np.testing.assert_array_equal(view, ref0[..., :2])
    if half is not None:
        np.testing.assert_array_equal(half, want[1][0])
    got = [fn(q) for q in qs]
    for g, w in zip(got, want, strict=True):
        for a, b in zip(g, w, strict=True) if isinstance(g, tuple) else [(g, w)]:
            np.testing.assert_array_equal(a, b)


def test_each_thread_has_its_own_internal_data():
    """Many threads hammer one model with different q; every result is its own q's."""
    model = _model(63, n_links=14)
    rng = np.random.default_rng(63)
    qs = _q(rng, model, 8)
    want = [(reference.com(model, q), reference.com_jacobian(model, q)) for q in qs]
    tip = model.frame_names[-1]
    tips = [reference.frame_placement(model, q, tip)[1] for q in qs]
    errors: list[str] = []
    start = threading.Barrier(4)

    def worker(k: int) -> None:
        start.wait()
        for i in range(800):
            j = (k + i) % len(qs)
            c, jac = model.com_and_jacobian(qs[j])
            c2 = model.com(qs[j])
            if not (np.allclose(c, want[j][0], atol=1e-12) and np.allclose(c2, c, atol=0)):
                errors.append(f"thread {k}, call {i}: CoM of another q")
            if not np.allclose(jac, want[j][1], atol=1e-12):
                errors.append(f"thread {k}, call {i}: Jacobian of another q")
            # several Python calls between the kernels: a shared buffer would be seen here
            if not np.allclose(model.frame_placement(qs[j], tip)[1], tips[j], atol=1e-12):
                errors.append(f"thread {k}, call {i}: frame placement of another q")
            if not np.allclose(model.chain_points(qs[j])[-1], want[j][0], atol=1e-12):
                errors.append(f"thread {k}, call {i}: chain of another q")

    old = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # switch threads as often as CPython allows
    try:
        threads = [threading.Thread(target=worker, args=(k,)) for k in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    finally:
        sys.setswitchinterval(old)
    assert not errors, errors[:3]


def test_pickle_and_with_parameters_get_their_own_buffers():
    model = _model(64, types=("revolute", "continuous", "fixed"))  # no prismatic: r only
    q = _q(np.random.default_rng(64), model)
    c = model.com(q)
    clone = pickle.loads(pickle.dumps(model))
    np.testing.assert_array_equal(clone.com(q), c)
    doubled = model.with_parameters(2.0 * np.asarray(model.r))  # CoM is linear in r
    np.testing.assert_allclose(doubled.com_and_jacobian(q)[0], 2.0 * c, atol=1e-14)
    np.testing.assert_array_equal(model.com(q), c)


def test_methods_take_any_array_like_and_raise_one_line_errors():
    model = _model(65, n_links=6)
    n = model.nq
    want = reference.com(model, np.zeros(n))
    frozen = np.zeros(n)
    frozen.flags.writeable = False
    for q in ([0.0] * n, np.zeros(n, dtype=int), np.zeros((n, 2))[:, 0], frozen):
        np.testing.assert_allclose(model.com_and_jacobian(q)[0], want, atol=1e-15)
        np.testing.assert_allclose(model.com(q), want, atol=1e-15)
    cases = [
        (np.zeros(n + 1), r"q: expected shape"),
        (np.full(n, np.nan), "non-finite"),
        ("abc", "q: expected an array of numbers"),
    ]
    for q, pattern in cases:
        for method in (model.com, model.com_jacobian, model.com_and_jacobian):
            with pytest.raises(sesc.SescInputError, match=pattern) as info:
                method(q)
            assert "\n" not in str(info.value)
    with pytest.raises(sesc.SescInputError, match="not a rotation"):
        model.com_and_jacobian(np.zeros(n), base_rotation=2 * np.eye(3))
    np.testing.assert_allclose(model.com(np.zeros(n)), want, atol=1e-15)  # still fine after


@pytest.mark.parametrize("method", ["com", "com_jacobian", "com_and_jacobian"])
def test_results_let_go_are_filled_again_not_reallocated(method):
    """The no-allocation claim: an array nobody holds any more comes back from a later call."""
    model = _model(67)
    rng = np.random.default_rng(67)
    fn = getattr(model, method)
    q1, q2 = _q(rng, model), _q(rng, model)
    first = fn(q1)
    arr = first[1] if method == "com_and_jacobian" else first
    gone = weakref.ref(arr)
    del first, arr
    later = [fn(q2) for _ in range(3)]  # the caller keeps these
    later = [x[1] if method == "com_and_jacobian" else x for x in later]
    assert gone() is not None and any(gone() is x for x in later)
    want = fn(q2)
    np.testing.assert_array_equal(later[0], want[1] if method == "com_and_jacobian" else want)
