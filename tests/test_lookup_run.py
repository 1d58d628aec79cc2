"""A run of interpolated points (a profile's preview, 301 of them every second) is the scalar
lookup at each point, bit for bit: the scalar ``interp_held`` is the independent answer."""

import random

import numpy as np

from ecoheat_core.lookup import interp_held, interp_held_run


def test_a_run_is_the_scalar_lookup_at_every_point_exactly():
    rng = random.Random(7)
    for _ in range(500):
        m = rng.randint(2, 300)
        xs = [float(k) for k in range(m)] if rng.random() < 0.5 else \
            sorted({rng.uniform(0.0, 400.0) for _ in range(m)} | {0.0, 400.0})
        ys = [rng.uniform(0.0, 20.0) for _ in xs]
        t0 = rng.choice([rng.uniform(-30.0, 430.0), round(rng.uniform(0.0, 4000.0)) * 0.1])
        dt = rng.choice([1.0, 0.1, rng.uniform(0.05, 3.0)])
        n = rng.randint(1, 320)
        run = interp_held_run(t0, dt, n, np.asarray(xs), np.asarray(ys))
        assert run == tuple(interp_held(t0 + k * dt, xs, ys) for k in range(n))
        assert all(type(v) is float for v in run)


def test_a_run_holds_both_ends():
    assert interp_held_run(-5.0, 1.0, 3, [0.0, 10.0], [2.0, 4.0]) == (2.0, 2.0, 2.0)
    assert interp_held_run(9.0, 1.0, 3, [0.0, 10.0], [2.0, 4.0]) == (3.8, 4.0, 4.0)
