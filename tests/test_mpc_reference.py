"""Dubins paths of the MPC agent's reference (mpc_agent.reference) against an independent closed form
(circle geometry in the world frame, every solution of each word, each one checked to reach the goal)
and against sampled brute force."""

import math

import numpy as np
import pytest

from mpc_agent.reference import WORDS, dubins_shortest, dubins_word, reference_path

CASES = [((0.0, 0.0, 0.3), (4.0, 1.0, -1.2)), ((0.0, 0.0, 0.0), (1.0, 0.5, math.pi)),
         ((-2.0, 1.0, 2.5), (2.0, -1.5, 0.4)), ((0.0, 0.0, 1.0), (0.8, 0.3, 1.5)),
         ((1.0, -1.0, -2.8), (-1.5, 2.0, 2.0)), ((0.0, 0.0, 0.0), (9.0, -2.0, 2.0)),
         ((0.0, 0.0, 0.5), (0.6, 1.0, -2.0)), ((3.0, 3.0, -1.0), (0.0, 0.0, 2.2))]
RADIUS = 1.3
TURN = {"L": 1.0, "R": -1.0, "S": 0.0}
_TWO_PI = 2.0 * math.pi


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


# ------------------------------------------------------------------ an independent closed form
def _angle(a):
    """a mod 2 pi in [0, 2 pi), round-off just below 2 pi read as 0 (a zero-length arc)."""
    r = a % _TWO_PI
    return 0.0 if r > _TWO_PI - 1e-9 else r


def _centre(x, y, th, k, radius):
    """Centre of the turning circle of direction k (+1 left) through (x, y) with heading th."""
    return np.array([x - k * radius * math.sin(th), y + k * radius * math.cos(th)])


def _heading_at(point, centre, k):
    """Heading of a boat on the circle about ``centre``, direction k, at ``point``."""
    d = (np.asarray(point) - centre) * k          # = radius (sin h, -cos h)
    return math.atan2(d[0], -d[1])


def _drive(start, word, segments, radius):
    """End pose after the segments (lengths [m]) of ``word`` from ``start``."""
    x, y, th = start
    for c, seg in zip(word, segments):
        if c == "S":
            x, y = x + seg * math.cos(th), y + seg * math.sin(th)
        else:
            x, y, th = (float(v) for v in _arc(x, y, th, TURN[c], seg / radius, radius))
    return x, y, th


def closed_form_segments(start, goal, radius, word):
    """Every solution (t, p, q) [m] of ``word``: the straight tangent to both turning circles (CSC), or a
    middle circle tangent to both (CCC). Written from the geometry in the world frame, independently of
    the normalised formulae of ``mpc_agent.reference``; each solution is driven and must reach the goal."""
    k1, k2, k3 = (TURN[c] for c in word)
    c1 = _centre(*start, k1, radius)
    c2 = _centre(*goal, k3, radius)
    dc = c2 - c1
    dist = float(np.hypot(*dc))
    out = []
    if word[1] == "S":
        if k1 == k3:                 # outer tangent: parallel to the centre line
            phis = [math.atan2(dc[1], dc[0]) if dist > 1e-12 else start[2]]
            straight = dist
        elif dist >= 2.0 * radius:   # inner tangent: crosses the centre line
            phis = [math.atan2(dc[1], dc[0]) + math.asin(2.0 * k1 * radius / dist)]
            straight = math.sqrt(max(dist * dist - 4.0 * radius * radius, 0.0))
        else:
            phis = []
        for phi in phis:
            out.append((radius * _angle(k1 * (phi - start[2])), straight, radius * _angle(k3 * (goal[2] - phi))))
    elif dist <= 4.0 * radius:       # a middle circle at 2 R from both centres: two of them
        mid, half = 0.5 * (c1 + c2), math.sqrt(max(4.0 * radius * radius - 0.25 * dist * dist, 0.0))
        normal = np.array([-dc[1], dc[0]]) / dist if dist > 1e-12 else np.array([0.0, 1.0])
        for c3 in (mid + half * normal, mid - half * normal):
            h1 = _heading_at(0.5 * (c1 + c3), c1, k1)   # where the first circle meets the middle one
            h2 = _heading_at(0.5 * (c3 + c2), c2, k3)   # ... and the middle one the last
            assert abs(_wrap(_heading_at(0.5 * (c1 + c3), c3, k2) - h1)) < 1e-9   # tangent, same heading
            out.append((radius * _angle(k1 * (h1 - start[2])), radius * _angle(k2 * (h2 - h1)),
                        radius * _angle(k3 * (goal[2] - h2))))
    for segs in out:
        end = _drive(start, word, segs, radius)
        assert math.hypot(end[0] - goal[0], end[1] - goal[1]) < 1e-9 and abs(_wrap(end[2] - goal[2])) < 1e-9
    return out


def closed_form_length(start, goal, radius, word):
    """Length [m] of the shortest solution of ``word`` (inf if it has none)."""
    return min((sum(s) for s in closed_form_segments(start, goal, radius, word)), default=math.inf)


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


def test_the_cases_cover_words_with_and_without_a_path():
    """Each word has a path in some case, and each word that can lack one (all but LSL, RSR) lacks it in
    another, so both branches of the per-word test below are exercised."""
    for word in WORDS:
        found = [math.isfinite(closed_form_length(a, b, RADIUS, word)) for a, b in CASES]
        assert any(found), word
        assert word in ("LSL", "RSR") or not all(found), word


@pytest.mark.parametrize("start,goal", CASES)
def test_closed_form_agrees_with_sampled_brute_force(start, goal):
    """The test's own reference, checked: the grid finds a path of a word exactly when the geometry does,
    of the same length to the grid's resolution."""
    for word in WORDS:
        exact = closed_form_length(start, goal, RADIUS, word)
        brute = brute_force_length(start, goal, RADIUS, word)
        assert math.isfinite(exact) == math.isfinite(brute), (word, exact, brute)
        if math.isfinite(exact):
            assert brute == pytest.approx(exact, abs=0.06 * RADIUS), word


@pytest.mark.parametrize("word", WORDS)
@pytest.mark.parametrize("start,goal", CASES)
def test_word_matches_the_closed_form(word, start, goal):
    radius = RADIUS
    path = dubins_word(start, goal, radius, word)
    exact = closed_form_length(start, goal, radius, word)
    if not math.isfinite(exact):
        assert path is None, f"{word}: a path of length {path.length:.3f} where the word has none"
        return
    assert path is not None, f"{word}: no path, but the word has one of length {exact:.3f}"
    assert path.length == pytest.approx(exact, abs=1e-9), word
    # Its segments, driven by the test's own arcs, end at the goal pose ...
    end = _drive(start, word, path.segments, radius)
    assert math.hypot(end[0] - goal[0], end[1] - goal[1]) < 1e-9 and abs(_wrap(end[2] - goal[2])) < 1e-9
    # ... and so does the path's own sampling.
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


def test_shortest_is_the_shortest_of_the_closed_forms():
    rng = np.random.default_rng(3)
    for _ in range(300):
        start, goal = rng.uniform(-10, 10, 3), rng.uniform(-10, 10, 3)
        radius = rng.uniform(0.5, 4.0)
        best = dubins_shortest(start, goal, radius)
        lengths = {w: closed_form_length(start, goal, radius, w) for w in WORDS}
        assert best.length == pytest.approx(min(lengths.values()), abs=1e-9)
        assert best.length == pytest.approx(lengths[best.word], abs=1e-9)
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
