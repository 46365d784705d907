"""Oriented-box overlap against an independent polygon-clipping reference."""

import numpy as np
import pytest
import torch

from mazone.core.collision import box_corners, boxes_overlap, neighbor_collisions, pairwise_collisions


def _clip(subject, clipper):
    """Sutherland-Hodgman clipping of convex polygon ``subject`` by convex ``clipper`` (CCW)."""
    out = list(subject)
    for i in range(len(clipper)):
        a, b = clipper[i], clipper[(i + 1) % len(clipper)]
        inp, out = out, []
        if not inp:
            break

        def inside(p, a=a, b=b):
            return (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]) >= 0

        def cross(p, q, a=a, b=b):
            r = np.array(q) - np.array(p)
            s = np.array(b) - np.array(a)
            t = ((a[0] - p[0]) * s[1] - (a[1] - p[1]) * s[0]) / (r[0] * s[1] - r[1] * s[0])
            return np.array(p) + t * r

        for j in range(len(inp)):
            p, q = inp[j], inp[(j + 1) % len(inp)]
            if inside(q):
                if not inside(p):
                    out.append(cross(p, q))
                out.append(q)
            elif inside(p):
                out.append(cross(p, q))
    return out


def _area(poly):
    if len(poly) < 3:
        return 0.0
    p = np.array(poly)
    return 0.5 * abs(np.dot(p[:, 0], np.roll(p[:, 1], -1)) - np.dot(p[:, 1], np.roll(p[:, 0], -1)))


def test_sat_matches_polygon_intersection_on_random_boxes():
    rng = np.random.default_rng(0)
    n = 3000
    a = np.stack(
        [
            rng.uniform(-4, 4, n),
            rng.uniform(-4, 4, n),
            rng.uniform(-np.pi, np.pi, n),
            rng.uniform(1, 6, n),
            rng.uniform(0.5, 3, n),
        ],
        -1,
    )
    b = np.stack(
        [
            rng.uniform(-4, 4, n),
            rng.uniform(-4, 4, n),
            rng.uniform(-np.pi, np.pi, n),
            rng.uniform(1, 6, n),
            rng.uniform(0.5, 3, n),
        ],
        -1,
    )
    got = boxes_overlap(torch.tensor(a), torch.tensor(b)).numpy()
    ca = box_corners(*[torch.tensor(a[:, k]) for k in range(5)]).numpy()
    cb = box_corners(*[torch.tensor(b[:, k]) for k in range(5)]).numpy()
    ref = np.array([_area(_clip(list(ca[i]), list(cb[i]))) > 1e-9 for i in range(n)])
    assert 0.2 < ref.mean() < 0.8  # the sample exercises both outcomes
    assert (got == ref).all()


def test_pairwise_and_neighbor_collisions_agree():
    rng = np.random.default_rng(1)
    w, v = 8, 12
    x = torch.tensor(rng.uniform(0, 20, (w, v)), dtype=torch.float32)
    y = torch.tensor(rng.uniform(0, 20, (w, v)), dtype=torch.float32)
    h = torch.tensor(rng.uniform(-3, 3, (w, v)), dtype=torch.float32)
    length, width = torch.full((w, v), 5.0), torch.full((w, v), 2.0)
    alive = torch.tensor(rng.uniform(size=(w, v)) < 0.8)
    full = pairwise_collisions(x, y, h, length, width, alive)
    idx = torch.arange(v).expand(w, v, v)
    valid = alive.unsqueeze(2) & alive.unsqueeze(1) & ~torch.eye(v, dtype=torch.bool)
    assert full.any() and not full.all()
    assert torch.equal(neighbor_collisions(x, y, h, length, width, idx, valid), full)
    assert not (full & ~alive).any()


@pytest.mark.slow
def test_compiled_neighbor_collisions_match_the_eager_test():
    """Compiled, the neighbour collision test makes the eager hits; one-sided candidate lists (car
    ``j`` in ``i``'s list, not ``i`` in ``j``'s) must mark both cars."""
    rng = np.random.default_rng(2)
    w, v, k = 16, 12, 3
    x = torch.tensor(rng.uniform(0, 15, (w, v)), dtype=torch.float32)
    y = torch.tensor(rng.uniform(0, 15, (w, v)), dtype=torch.float32)
    h = torch.tensor(rng.uniform(-3, 3, (w, v)), dtype=torch.float32)
    length, width = torch.full((w, v), 5.0), torch.full((w, v), 2.0)
    idx = torch.tensor(rng.integers(0, v, (w, v, k)))
    valid = idx != torch.arange(v).view(1, v, 1)
    want = neighbor_collisions(x, y, h, length, width, idx, valid)
    got = torch.compile(neighbor_collisions, dynamic=False)(x, y, h, length, width, idx, valid)
    # One-sided pairs with a hit exist, so a test marking only its row cars would fail.
    hit_pairs = [(wi, i, int(j)) for wi in range(w) for i in range(v) for j in idx[wi, i] if want[wi, i]]
    assert any(int(i) not in idx[wi, j].tolist() for wi, i, j in hit_pairs if want[wi, j])
    assert torch.equal(got, want)


def test_touching_boxes_do_not_overlap_and_nested_boxes_do():
    def ov(a, b):
        return bool(boxes_overlap(torch.tensor([a], dtype=torch.float64), torch.tensor([b], dtype=torch.float64)))

    assert not ov([0, 0, 0, 4, 2], [4, 0, 0, 4, 2])  # end to end, touching
    assert ov([0, 0, 0, 4, 2], [3.99, 0, 0, 4, 2])
    assert not ov([0, 0, np.pi / 2, 4, 2], [0, 4, -np.pi / 2, 4, 2])  # the same, turned
    assert not ov([0, 0, 0, 4, 2], [0, 2, 0, 4, 2])  # side by side, touching
    assert ov([0, 0, 0, 4, 2], [0, 0, 0.3, 1, 0.5])  # one inside the other
    # corner to corner across the diagonal: apart only on a rotated box's own axis
    assert not ov([0, 0, 0, 2, 2], [2.0, 2.0, np.pi / 4, 2, 2])
    assert ov([0, 0, 0, 2, 2], [1.6, 1.6, np.pi / 4, 2, 2])
