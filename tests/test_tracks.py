"""Track files in the public layout, their errors, the built-in track and generated circuits."""

import itertools

import numpy as np
import pytest

from exampc.tracks import (
    BUILTIN_WIDTH,
    CHICANE_LENGTH,
    LONG_STRAIGHT,
    NARROW_WIDTH,
    TrackError,
    builtin_track,
    circuit_track,
    load_track,
    parse_track,
    track_from_arg,
)


def stadium_points(s: np.ndarray, straight: float, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Points (m) at arc lengths s (m) along a stadium: two straights joined by half circles."""
    x, y = np.empty(len(s)), np.empty(len(s))
    for i, si in enumerate(s):
        if si < straight:
            x[i], y[i] = si, -radius
        elif si < straight + np.pi * radius:
            a = (si - straight) / radius - np.pi / 2
            x[i], y[i] = straight + radius * np.cos(a), radius * np.sin(a)
        elif si < 2 * straight + np.pi * radius:
            x[i], y[i] = straight - (si - straight - np.pi * radius), radius
        else:
            a = (si - 2 * straight - np.pi * radius) / radius + np.pi / 2
            x[i], y[i] = radius * np.cos(a), radius * np.sin(a)
    return x, y


def oval_rows(n: int = 60, radius: float = 80.0, straight: float = 200.0) -> np.ndarray:
    """A stadium oval as public-format rows x, y, w_right, w_left (m), counter-clockwise."""
    perimeter = 2 * straight + 2 * np.pi * radius
    s = np.linspace(0.0, perimeter, n, endpoint=False)
    x, y = stadium_points(s, straight, radius)
    w_right = 5.0 + np.sin(s / perimeter * 2 * np.pi)
    return np.column_stack([x, y, w_right, np.full(n, 4.0)])


def write(tmp_path, rows, header="# x_m,y_m,w_tr_right_m,w_tr_left_m", name="track.csv"):
    lines = ([header] if header else []) + [",".join(str(v) for v in r) for r in rows]
    f = tmp_path / name
    f.write_text("\n".join(lines) + "\n")
    return f


def test_public_file_loads(tmp_path):
    rows = oval_rows()
    track = load_track(write(tmp_path, rows))
    assert track.centerline.closed
    assert track.length == pytest.approx(2 * 200.0 + 2 * np.pi * 80.0, rel=2e-3)
    s, w, _ = track.centerline.to_frenet(rows[:, 0], rows[:, 1])
    assert np.max(np.abs(w)) < 0.5  # the smoothed centerline stays near the points
    np.testing.assert_allclose(track.right(s), rows[:, 2], atol=1e-6)
    np.testing.assert_allclose(track.left(s), 4.0)
    # Curvature is continuous and near 1/80 on the bends, near 0 on the straights.
    kappa = track.centerline.curvature(np.linspace(0.0, track.length, 5000))
    assert np.max(np.abs(np.diff(kappa))) < 2e-3
    # (The spline overshoots a little where the stadium's curvature jumps.)
    assert np.median(kappa[kappa > 0.006]) == pytest.approx(1 / 80.0, rel=0.05)
    assert np.median(np.abs(kappa[kappa < 0.006])) < 1e-3


def test_header_optional_and_repeated_first_point(tmp_path):
    rows = oval_rows()
    plain = load_track(write(tmp_path, rows, header=None))
    repeated = load_track(write(tmp_path, np.vstack([rows, rows[:1]]), name="again.csv"))
    assert repeated.length == pytest.approx(plain.length, rel=1e-6)


def test_any_line_ending_reads_the_same(tmp_path):
    unix = write(tmp_path, oval_rows())
    plain = load_track(unix)
    for ending in ("\r\n", "\r"):  # as a file and as text sent to the API (not translated)
        other = tmp_path / "other.csv"
        other.write_bytes(unix.read_bytes().replace(b"\n", ending.encode()))
        assert load_track(other).length == pytest.approx(plain.length, rel=1e-12)
        text = unix.read_text().replace("\n", ending)
        assert parse_track("sent", text).length == pytest.approx(plain.length, rel=1e-12)


def test_not_a_csv_table(tmp_path):
    f = tmp_path / "track.csv"
    f.write_text("0,0,1,1\n1," + "9" * 200_000 + ",1,1\n")
    with pytest.raises(TrackError, match=r"track.csv: not a CSV table \(field larger than"):
        load_track(f)


def bad(rows, row: int, col: int, value):
    cells = [[str(v) for v in r] for r in rows]
    cells[row][col] = value
    return cells


@pytest.mark.parametrize(
    "mutate, match",
    [
        (lambda r: r[:6], r"track.csv: 6 centerline points, a track needs at least 10"),
        (
            lambda r: r[:40],
            r"track.csv: not closed, the last point \(row 41\) is .* m from the first",
        ),
        (lambda r: bad(r, 9, 3, "-1.5"), r"track.csv, row 11, column w_tr_left_m: width -1.5 m"),
        (lambda r: bad(r, 4, 1, "abc"), r"track.csv, row 6, column y_m: 'abc' is not a finite"),
        (lambda r: bad(r, 4, 0, "nan"), r"track.csv, row 6, column x_m: 'nan' is not a finite"),
        (lambda r: [*r[:3], r[3][:3], *r[4:]], r"track.csv, row 5: 3 columns, expected 4"),
        (lambda r: [*r[:5], r[4], *r[5:]], r"track.csv, rows 6 and 7: the same point twice"),
    ],
)
def test_malformed_files(tmp_path, mutate, match):
    with pytest.raises(TrackError, match=match):
        load_track(write(tmp_path, mutate(oval_rows())))


def test_missing_file(tmp_path):
    with pytest.raises(TrackError, match="cannot read the track file"):
        load_track(tmp_path / "nope.csv")


def test_explicit_closure_tolerance(tmp_path):
    rows = oval_rows()[:-3]  # a gap of four spacings
    f = write(tmp_path, rows)
    with pytest.raises(TrackError, match="not closed"):
        load_track(f)
    assert load_track(f, closure_tolerance=60.0).centerline.closed


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_builtin_track(seed):
    track = builtin_track(seed)
    assert track.name == f"builtin-{seed}"
    assert 3500.0 <= track.length <= 5000.0
    s = np.arange(0.0, track.length, 1.0)
    kappa = track.centerline.curvature(s)
    # The first LONG_STRAIGHT m are straight; corners of varied radius follow.
    assert np.max(np.abs(kappa[s < LONG_STRAIGHT - 10.0])) < 1e-3
    radii = 1.0 / np.abs(kappa[np.abs(kappa) > 1e-3])
    assert radii.min() < 60.0 and np.percentile(radii, 90) > 100.0
    # Not self-intersecting: edges of parts far apart along the track stay apart.
    e = track.edges(step=5.0)
    pts = np.column_stack([e["x"], e["y"]])[:-1]
    along = np.abs(e["s"][:-1, None] - e["s"][None, :-1])
    along = np.minimum(along, track.length - along)
    dist = np.linalg.norm(pts[:, None] - pts[None, :], axis=-1)
    assert np.min(dist[along > 150.0]) > 2 * BUILTIN_WIDTH
    np.testing.assert_allclose(track.left(s), BUILTIN_WIDTH)


def test_builtin_is_deterministic_and_round_trips(tmp_path):
    a, b = builtin_track(5), builtin_track(5)
    np.testing.assert_array_equal(a.edges()["x"], b.edges()["x"])
    assert builtin_track(6).length != a.length
    f = tmp_path / "builtin.csv"
    f.write_text(a.to_csv())
    again = track_from_arg(str(f))
    assert again.length == pytest.approx(a.length, rel=1e-3)
    assert track_from_arg("builtin", seed=5).length == a.length


def test_a_short_builtin_track_keeps_the_long_straight():
    track = builtin_track(0, corners=5, length=(2000.0, 3000.0))
    assert 2000.0 <= track.length <= 3000.0
    s = np.arange(0.0, track.length, 1.0)
    kappa = track.centerline.curvature(s)
    assert np.max(np.abs(kappa[s < LONG_STRAIGHT - 10.0])) < 1e-3
    assert np.sum(np.diff((np.abs(kappa) > 1e-3).astype(int)) == 1) >= 4  # corners after it
    with pytest.raises(TrackError, match="3 corners or more"):
        builtin_track(0, corners=2)
    with pytest.raises(TrackError, match="no valid built-in track"):
        builtin_track(0, corners=10, length=(1000.0, 1200.0), attempts=5)


def corners_of(track, threshold: float = 2e-3):
    """(start, end, mean curvature) of each stretch (m) bending one way by > threshold 1/m."""
    s = np.arange(0.0, track.length, 1.0)
    kappa = track.curvature(s)
    hand = np.where(np.abs(kappa) > threshold, np.sign(kappa), 0.0)
    change = np.flatnonzero(np.diff(hand)) + 1
    bounds = np.concatenate([[0], change, [len(s)]])
    return [
        (s[a], s[b - 1], kappa[a:b].mean())
        for a, b in itertools.pairwise(bounds)
        if hand[a] != 0.0 and a > 0  # the last corner's averaged tail reaches past s = 0
    ]


# Long seed 14 takes over 200 random layouts (a TrackError at the old limit).
@pytest.mark.parametrize("seed, short", [(0, False), (3, False), (14, False), (1, True), (2, True)])
def test_generated_circuits_have_the_features_of_real_ones(seed, short):
    track = circuit_track(seed, short=short)
    assert (1400.0 <= track.length <= 2400.0) if short else (3500.0 <= track.length <= 5500.0)
    corners = corners_of(track)
    # A long straight from the start into a chicane: opposite hands within CHICANE_LENGTH m.
    (a0, _b0, k0), (_a1, b1, k1) = corners[:2]
    assert a0 > (350.0 if short else 750.0)
    assert np.sign(k0) == -np.sign(k1) and b1 - a0 < CHICANE_LENGTH + 25.0  # + the averaging
    # A hairpin: 12-20 m radius (its apex), a half turn.
    s = np.arange(0.0, track.length, 1.0)
    kappa = track.centerline.curvature(s)
    apex = int(np.argmax(np.abs(kappa)))
    assert 11.0 < 1.0 / abs(kappa[apex]) < 21.0
    hairpin = next(c for c in corners if c[0] <= s[apex] <= c[1])
    turn = abs(np.trapezoid(track.curvature(s[int(hairpin[0]) : int(hairpin[1])]), dx=1.0))
    assert np.radians(140.0) < turn < np.radians(180.0)
    # Narrow stretches of NARROW_WIDTH m, the hairpin on one; BUILTIN_WIDTH elsewhere.
    assert set(track.width_left) == set(track.width_right) == {NARROW_WIDTH, BUILTIN_WIDTH}
    assert track.left(s[apex]) == NARROW_WIDTH
    # The long circuits also have fast sweepers (150 m radius or more) and a second chicane
    # after a straight.
    chicanes = [
        (a, c)
        for (_, end, _), (a, _, ka), (_, c, kc) in zip(
            corners, corners[1:], corners[2:], strict=False
        )
        if np.sign(ka) != np.sign(kc) and c - a < CHICANE_LENGTH + 25.0 and a - end > 350.0
    ]
    assert len(chicanes) + 1 >= (1 if short else 2)  # + the first one
    if not short:
        assert max(1.0 / abs(k) for _, _, k in corners) > 150.0
    # One full turn round the lap.
    total = np.trapezoid(track.centerline.curvature(s), dx=1.0)
    assert total == pytest.approx(2 * np.pi, abs=0.05)


def test_digitizing_noise_and_the_averaged_curvature():
    clean, noisy = circuit_track(2, short=True), circuit_track(2, short=True, noise=0.2)
    assert noisy.name == "circuit-2-short-noisy"
    s = np.arange(0.0, clean.length, 1.0)
    on_noisy, w, _ = noisy.centerline.to_frenet(*clean.centerline.position(s))
    assert 0.02 < np.sqrt(np.mean(w**2)) < 0.2  # the noise moved the centerline
    # The spline through the noisy points wiggles; the averaged curvature does not.
    raw = noisy.centerline.curvature(on_noisy) - clean.centerline.curvature(s)
    averaged = noisy.curvature(on_noisy) - clean.curvature(s)
    assert np.sqrt(np.mean(averaged**2)) < 0.5 * np.sqrt(np.mean(raw**2))
    assert np.abs(averaged).max() < 0.5 * np.abs(raw).max()
    # The average keeps what the corners turn.
    assert np.trapezoid(noisy.curvature(s), dx=1.0) == pytest.approx(2 * np.pi, abs=0.05)
    assert track_from_arg("circuit", seed=4).name == "circuit-4"
    # as campaigns name them, the seed in the name (and it wins over the argument)
    assert track_from_arg("circuit:4", seed=9).name == "circuit-4"
    assert track_from_arg("builtin:5").length == builtin_track(5).length
    with pytest.raises(TrackError, match=r"'circuit:<seed>'"):
        track_from_arg("circuit:four")
