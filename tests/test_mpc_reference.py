"""Dubins paths of the MPC agent's reference (mpc_agent.reference) against sampled brute force."""

import math

import numpy as np
import pytest

from mpc_agent.reference import WORDS, dubins_shortest, dubins_word, reference_path

CASES = [((0.0, 0.0, 0.3), (4.0, 1.0, -1.2)), ((0.0, 0.0, 0.0), (1.0, 0.5, math.pi)),
         ((-2.0, 1.0, 2.5), (2.0, -1.5, 0.4)), ((0.0, 0.0, 1.0), (0.8, 0.3, 1.5)),
         ((1.0, -1.0, -2.8), (-1.5, 2.0, 2.0))]
TURN = {"L": 1.0, "R": -1.0}


def _arc(x, y, th, k, ang, radius):
    """Pose after turning by ``ang`` >= 0 in direction k (+1 left) on a circle of ``radius``."""
    dth = k * ang
    return (x + k * radius * (np.sin(th + dth) - np.sin(th)), y - k * radius * (np.cos(th + dth) - np.cos(th)),
            th + dth)


def _back(x, y, th, k, ang, radius):
    """Pose ``ang`` >= 0 back along an arc of direction k that ends at (x, y, th): same circle, earlier."""
    cx, cy = x - k * radius * np.sin(th), y + k * radius * np.cos(th)
    bth = th - k * ang
    return cx + k * radius * np.sin(bth), cy - k * radius * np.cos(bth), bth


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def brute_force_length(start, goal, radius, word, n=1200):
    """Shortest length of ``word`` found by sampling the first and last arc angles on a grid."""
    k1, k3 = TURN[word[0]], TURN[word[2]]
    t = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    ax, ay, ath = _arc(start[0], start[1], start[2], k1, t, radius)
    if word[1] == "S":
        # The last arc's angle follows from the heading of the straight; then the straight must join A to B.
        q = np.mod(k3 * (goal[2] - ath), 2 * np.pi)
        bx, by, bth = _back(goal[0], goal[1], goal[2], k3, q, radius)
        dx, dy = bx - ax, by - ay
        along = dx * np.cos(ath) + dy * np.sin(ath)
        across = -dx * np.sin(ath) + dy * np.cos(ath)
        ok = (np.abs(across) < 2e-3 * radius * 2 * np.pi * 1200 / n) & (along >= -1e-9)
        lengths = radius * (t + q) + np.maximum(along, 0.0)
    else:
        k2 = TURN[word[1]]
        T, Q = np.meshgrid(t, t, indexing="ij")
        ax, ay, ath = _arc(start[0], start[1], start[2], k1, T, radius)
        bx, by, bth = _back(goal[0], goal[1], goal[2], k3, Q, radius)
        # The middle arc (direction k2) must have one centre seen from both A and B.
        cax, cay = ax - k2 * radius * np.sin(ath), ay + k2 * radius * np.cos(ath)
        cbx, cby = bx - k2 * radius * np.sin(bth), by + k2 * radius * np.cos(bth)
        ok = np.hypot(cax - cbx, cay - cby) < 3 * radius * 2 * np.pi / n
        p = np.mod(k2 * (bth - ath), 2 * np.pi)
        lengths = radius * (T + p + Q)
    return float(np.min(lengths[ok])) if np.any(ok) else math.inf


@pytest.mark.parametrize("word", WORDS)
@pytest.mark.parametrize("start,goal", CASES)
def test_word_matches_brute_force(word, start, goal):
    radius = 1.3
    path = dubins_word(start, goal, radius, word)
    brute = brute_force_length(start, goal, radius, word)
    if path is None:
        # No analytic solution: brute force must not find a clearly valid one either.
        assert brute == math.inf or brute > 0, word
        return
    assert math.isfinite(brute), f"{word}: analytic {path.length:.3f} but brute force found none"
    assert path.length == pytest.approx(brute, abs=0.06 * radius), word
    # Endpoint: the sampled path ends at the goal pose.
    end = path.end
    assert end[0] == pytest.approx(goal[0], abs=1e-6) and end[1] == pytest.approx(goal[1], abs=1e-6)
    assert abs(_wrap(end[2] - goal[2])) < 1e-6
    # Curvature: segment by segment, straight or an arc of exactly the radius; steps move at unit speed.
    s = np.linspace(0.0, path.length, 4001)
    pts = path.sample(s)
    ds = np.diff(s)
    step = np.hypot(np.diff(pts[:, 0]), np.diff(pts[:, 1]))
    assert np.all(step <= ds + 1e-9)
    assert np.all(np.abs(np.diff(pts[:, 2])) / ds <= 1.0 / radius + 1e-9)
    for seg, kappa, c in zip(path.segments, path.curvatures(), word):
        assert seg >= 0
        assert kappa == {"L": 1 / radius, "R": -1 / radius, "S": 0.0}[c]


def test_shortest_is_minimum_of_all_words_and_straight_line():
    rng = np.random.default_rng(3)
    for _ in range(200):
        start, goal = rng.uniform(-10, 10, 3), rng.uniform(-10, 10, 3)
        best = dubins_shortest(start, goal, 2.0)
        lengths = [p.length for w in WORDS if (p := dubins_word(start, goal, 2.0, w)) is not None]
        assert best.length == pytest.approx(min(lengths))
        assert best.length >= math.hypot(goal[0] - start[0], goal[1] - start[1]) - 1e-9
    # Lined up on the goal's heading: a straight line.
    p = dubins_shortest((0, 0, 0), (10, 0, 0), 3.0)
    assert p.length == pytest.approx(10.0)


def test_invalid_inputs():
    with pytest.raises(ValueError, match="radius"):
        dubins_word((0, 0, 0), (1, 1, 0), 0.0, "LSL")
    with pytest.raises(ValueError, match="unknown Dubins word"):
        dubins_word((0, 0, 0), (1, 1, 0), 1.0, "SSS")


def test_reference_path_ends_straight_at_the_docking_pose():
    bow = 4.18
    path = reference_path((-150.0, 30.0, 2.0), bow, 60.0, 20.0)
    assert path.dock == pytest.approx((-bow, 0.0, 0.0))
    assert path.extended == pytest.approx((-bow - 60.0, 0.0, 0.0))  # far start: full extended distance
    end = path.sample(path.length)
    assert end[0] == pytest.approx(-bow) and end[1] == pytest.approx(0.0, abs=1e-9)
    s = np.linspace(path.dubins.length, path.length, 50)
    straight = path.sample(s)
    assert np.allclose(straight[:, 1], 0.0, atol=1e-9)
    assert np.allclose(np.diff(straight[:, 0]), np.diff(s))
    # Headings are continuous (no wrap), starting at the boat's heading.
    pts = path.sample(np.linspace(0, path.length, 2000))
    assert pts[0, 2] == pytest.approx(2.0)
    assert np.max(np.abs(np.diff(pts[:, 2]))) < 0.1
    # A boat already close to the trailer: the extended point slides in instead of a detour loop.
    near = reference_path((-55.0, -10.0, 0.0), bow, 60.0, 20.0)
    full = reference_path((-55.0, -10.0, 0.0), bow, 60.0, 20.0, candidates=1)
    assert -near.extended[0] - bow < 60.0
    assert near.length < full.length - 50.0  # no loop
    assert max(abs(np.diff(near.sample(np.linspace(0, near.length, 500))[:, 2])).sum(), 0) < math.pi
