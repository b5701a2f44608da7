"""Traffic statistics (sammp_ext.stats): hand-worked cases, comparison, thinning, the cache
and raw readers, the command line, and the real NGSIM US-101 subset."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import ks_2samp

from sammp_ext.cli import main
from sammp_ext.data.schema import Recording, make_tracks_table
from sammp_ext.errors import ConfigError, DataError, SammpError
from sammp_ext.stats import (
    DISTRIBUTIONS,
    SCALARS,
    TrafficStats,
    compare_stats,
    load_recordings_for_stats,
    traffic_stats,
)
from sammp_ext.stats.traffic import band_origin_of

HZ = 10.0
HALF = 5  # smoothing half window at 10 Hz with smooth_s = 1.0 (11 frames)
ACCEL = 2 * HALF + 2  # frames on each side an acceleration needs (speed smoothed again)
JERK = 3 * HALF + 3


def vehicle(vid: int, frames: np.ndarray, x: np.ndarray, y: np.ndarray, lane=None) -> dict:
    n = len(frames)
    lanes = np.full(n, -1) if lane is None else np.broadcast_to(np.asarray(lane), (n,))
    return {
        "vehicle_id": np.full(n, vid),
        "frame": np.asarray(frames),
        "x": np.broadcast_to(np.asarray(x, dtype=float), (n,)),
        "y": np.broadcast_to(np.asarray(y, dtype=float), (n,)),
        "lane_id": lanes,
    }


def recording(vehicles: list[dict], name: str = "road", hz: float = HZ) -> Recording:
    cols = {k: np.concatenate([v[k] for v in vehicles]) for k in vehicles[0]}
    lane = np.ma.masked_less(cols.pop("lane_id"), 0)
    table = make_tracks_table(source=name, recording=name, hz=hz, lane_id=lane, **cols)
    return Recording(name, hz, table)


def test_constant_speed_exact() -> None:
    f = np.arange(100)
    t = f / HZ
    stats = traffic_stats([recording([vehicle(1, f, 2.0 + 0.3 * t, 20.0 + 12.5 * t, 1)])])
    d = stats.distributions
    assert set(d) == set(DISTRIBUTIONS) and set(stats.scalars) == set(SCALARS)
    # the stencils: speed needs HALF + 1 frames on each side, acceleration ACCEL, jerk JERK
    assert len(d["speed"]) == 100 - 2 * (HALF + 1)
    assert len(d["acceleration"]) == 100 - 2 * ACCEL
    assert len(d["jerk"]) == 100 - 2 * JERK
    np.testing.assert_allclose(d["speed"], np.hypot(0.3, 12.5), atol=1e-9)
    np.testing.assert_allclose(d["lateral_speed"], 0.3, atol=1e-9)
    np.testing.assert_allclose(d["acceleration"], 0.0, atol=1e-8)
    np.testing.assert_allclose(d["jerk"], 0.0, atol=1e-6)
    assert stats.scalars["rows"] == 100 and stats.scalars["vehicles"] == 1
    assert stats.scalars["vehicle_km"] == pytest.approx(12.5 * 9.9 / 1000)
    assert stats.scalars["share_below_5_ms"] == 0.0
    assert stats.percentiles("speed") == pytest.approx((np.hypot(0.3, 12.5),) * 3)


def test_constant_acceleration_exact() -> None:
    f = np.arange(120)
    t = f / HZ
    a, v0 = 1.5, 4.0
    stats = traffic_stats([recording([vehicle(1, f, 1.0, v0 * t + 0.5 * a * t * t, 1)])])
    d = stats.distributions
    np.testing.assert_allclose(d["acceleration"], a, atol=1e-8)
    np.testing.assert_allclose(d["jerk"], 0.0, atol=1e-6)
    rows = np.arange(HALF + 1, 120 - HALF - 1)
    np.testing.assert_allclose(d["speed"], v0 + a * rows / HZ, atol=1e-9)


def test_smoothing_damps_position_noise() -> None:
    """5 cm white noise on a constant speed: the noise left in each derivative (the
    figures of the module doc), with and without smoothing the derivatives again."""
    f = np.arange(20_000)
    rng = np.random.default_rng(0)
    y = 15.0 * f / HZ + rng.normal(0.0, 0.05, len(f))
    rec = recording([vehicle(1, f, 1.85, y, 1)])
    d = traffic_stats([rec]).distributions
    assert np.std(d["speed"]) == pytest.approx(0.045, rel=0.1)
    assert np.std(d["acceleration"]) == pytest.approx(0.062, rel=0.1)
    assert np.std(d["jerk"]) == pytest.approx(0.094, rel=0.1)
    once = traffic_stats([rec], smooth_derivatives=False).distributions
    assert len(once["jerk"]) == len(f) - 2 * (HALF + 3)
    assert np.std(once["acceleration"]) == pytest.approx(0.32, rel=0.1)
    assert np.std(once["jerk"]) == pytest.approx(2.8, rel=0.1)


def test_no_smoothing_and_gaps() -> None:
    """A gap cuts a track into runs: no stencil crosses it."""
    f = np.r_[np.arange(0, 20), np.arange(25, 45)]
    stats = traffic_stats([recording([vehicle(1, f, 1.0, 10.0 * f / HZ, 1)])], smooth_s=0.0)
    assert len(stats.distributions["speed"]) == 2 * (20 - 2)
    np.testing.assert_allclose(stats.distributions["speed"], 10.0, atol=1e-9)


def test_headways_two_vehicles_one_lane() -> None:
    """The follower drives at 10 m/s, its leader at 12 m/s from 25 m ahead: at frame f the
    gap is 25 + 0.2 f m and the time headway divides it by the follower's 10 m/s (by the
    leader's 12 m/s it would be 1/6 smaller)."""
    f = np.arange(60)
    t = f / HZ
    follower = vehicle(1, f, 1.85, 100.0 + 10.0 * t, 1)
    leader = vehicle(2, f, 1.85, 125.0 + 12.0 * t, 1)
    beside = vehicle(3, f, 5.55, 110.0 + 10.0 * t, 2)  # other lane: nobody's leader
    stats = traffic_stats([recording([follower, leader, beside])])
    d = stats.distributions
    assert len(d["space_headway"]) == 60  # the follower at every frame, in frame order
    np.testing.assert_allclose(d["space_headway"], 25.0 + 0.2 * f, atol=1e-9)
    known = f[HALF + 1 : 60 - (HALF + 1)]  # where the follower's speed is known
    np.testing.assert_allclose(d["time_headway"], 2.5 + 0.02 * known, atol=1e-9)


def test_time_headway_needs_moving_follower() -> None:
    f = np.arange(40)
    stopped = vehicle(1, f, 1.85, 50.0, 1)
    ahead = vehicle(2, f, 1.85, 58.0, 1)
    stats = traffic_stats([recording([stopped, ahead])])
    np.testing.assert_allclose(stats.distributions["space_headway"], 8.0)
    assert len(stats.distributions["time_headway"]) == 0


def test_lane_change_counted_once_per_vehicle_km() -> None:
    f = np.arange(100)
    y = 10.0 * f / HZ  # 99 m over the track
    changer = vehicle(1, f, 1.85, y, np.where(f < 50, 1, 2))
    keeper = vehicle(2, f, 5.55, y + 40.0, 2)
    stats = traffic_stats([recording([changer, keeper])])
    assert stats.scalars["vehicle_km"] == pytest.approx(2 * 0.099)
    assert stats.scalars["lane_changes_per_vehicle_km"] == pytest.approx(1 / 0.198)


def test_bands_noise_near_a_border_is_not_a_lane_change() -> None:
    f = np.arange(150)
    y = 12.0 * f / HZ
    flicker = np.where(f % 2 == 0, 3.65, 3.75)  # the border of bands 1 and 2 is at 3.7 m
    changer = vehicle(1, f, np.where(f < 50, 1.85, np.where(f < 80, flicker, 5.55)), y)
    wanderer = vehicle(2, f, np.where(f % 3 == 0, 3.69, 3.71), y + 50.0)
    edge = vehicle(3, f, 0.0, y + 100.0)  # sets the origin of the bands: x = 0
    stats = traffic_stats([recording([changer, wanderer, edge])])
    assert stats.params["lane_methods"] == {"road": "bands"}
    km = 3 * 12.0 * 14.9 / 1000
    assert stats.scalars["vehicle_km"] == pytest.approx(km)
    assert stats.scalars["lane_changes_per_vehicle_km"] == pytest.approx(1 / km)
    # without the persistence rule every flicker would count
    raw = traffic_stats([recording([changer, wanderer, edge])], lane_change_persist_s=0.0)
    assert raw.scalars["lane_changes_per_vehicle_km"] > 50 / km


def test_share_below_5_ms() -> None:
    slow = vehicle(1, np.arange(100), 1.85, 3.0 * np.arange(100) / HZ, 1)
    fast = vehicle(2, np.arange(200), 5.55, 10.0 * np.arange(200) / HZ, 2)
    stats = traffic_stats([recording([slow, fast])])
    n_slow, n_fast = 100 - 2 * (HALF + 1), 200 - 2 * (HALF + 1)
    assert stats.scalars["share_below_5_ms"] == pytest.approx(n_slow / (n_slow + n_fast))


def test_vehicles_per_scene_by_hand() -> None:
    f = np.arange(5)  # one scene frame (0); too short for any speed
    cars = [(1, 1, 0.0), (2, 1, 20.0), (3, 2, 45.0), (4, 3, 10.0), (5, 2, -29.0), (6, 1, 100.0)]
    rec = recording([vehicle(v, f, 1.85 + 3.7 * (lane - 1), y, lane) for v, lane, y in cars])
    stats = traffic_stats([rec])
    # 1: itself, 2 (20 m), 5 (lane 2, 29 m); 2: 1, itself, 3 (lane 2, 25 m); 3: 2, itself;
    # 4: alone (3 is 35 m away); 5: 1, itself; 6: alone
    assert sorted(stats.distributions["vehicles_per_scene"]) == [1, 1, 2, 2, 3, 3]
    assert len(stats.distributions["scene_speed_variance"]) == 0


def test_scene_speed_variance_by_hand() -> None:
    f = np.arange(100)
    t = f / HZ
    cars = [vehicle(k + 1, f, 1.85, 3.0 * k + (10.0 + k) * t, 1) for k in range(3)]
    stats = traffic_stats([recording(cars)])
    d = stats.distributions
    # scene frames 0, 10, ..., 90; every car within 30 m of the others throughout
    np.testing.assert_array_equal(d["vehicles_per_scene"], np.full(30, 3.0))
    # speeds are known from frame 6 to 93: scenes at frames 10 ... 90, 3 centres each
    assert len(d["scene_speed_variance"]) == 27
    np.testing.assert_allclose(d["scene_speed_variance"], np.var([10.0, 11.0, 12.0]), atol=1e-9)


def test_lane_sources() -> None:
    f = np.arange(30)
    rec = recording([vehicle(1, f, 1.0, f * 1.0), vehicle(2, f, 4.0, f * 1.0 + 5.0, 1)])
    with pytest.raises(DataError, match="lane_id"):
        traffic_stats([rec], lane_source="data")
    assert traffic_stats([rec]).params["lane_methods"] == {"road": "bands"}
    # bands of 3.7 m from x = 1.0: the two vehicles are in bands 1 and 1 -> a leader
    assert len(traffic_stats([rec], lane_source="bands").distributions["space_headway"]) == 30
    narrow = traffic_stats([rec], lane_source="bands", lane_width_m=2.0)
    assert len(narrow.distributions["space_headway"]) == 0
    with pytest.raises(ConfigError, match="lane_source"):
        traffic_stats([rec], lane_source="centerlines")
    with pytest.raises(ConfigError, match="thin"):
        traffic_stats([rec], thin=0)


def test_band_origin() -> None:
    lat = np.r_[np.full(50, 1.75), np.full(50, 5.25), np.full(50, 8.75)]  # centres, 3.5 m
    assert band_origin_of(lat, 3.5) == 1.75  # "min": the smallest, here a lane centre
    assert band_origin_of(lat, 3.5, "fit") == pytest.approx(0.0, abs=1e-9)
    assert band_origin_of(lat + 0.45, 3.5, "fit") == pytest.approx(0.45, abs=1e-9)
    assert band_origin_of(lat, 3.5, 0.3) == 0.3


def test_compare_stats_is_scipy_ks() -> None:
    rng = np.random.default_rng(1)

    def fake(scale: float, rows: float) -> TrafficStats:
        d = {k: rng.normal(0.0, scale, 500 + 7 * i) for i, k in enumerate(DISTRIBUTIONS)}
        d["jerk"] = np.zeros(0)
        return TrafficStats("x", d, {k: rows + i for i, k in enumerate(SCALARS)})

    a, b = fake(1.0, 10.0), fake(1.3, 8.0)
    comparison = compare_stats(a, b)
    for name in DISTRIBUTIONS:
        if name == "jerk":
            assert np.isnan(comparison[name]["ks"]) and np.isnan(comparison[name]["p"])
            continue
        ref = ks_2samp(a.distributions[name], b.distributions[name])
        assert comparison[name] == {"ks": ref.statistic, "p": ref.pvalue}
    for i, name in enumerate(SCALARS):
        va, vb = 10.0 + i, 8.0 + i
        assert comparison[name] == {"a": va, "b": vb, "relative_error": (va - vb) / vb}
    assert compare_stats(a, a)["speed"]["ks"] == 0.0


def many_vehicles(name: str, count: int) -> Recording:
    f = np.arange(20)
    return recording(
        [vehicle(v, f, 1.85 + 3.7 * (v % 3), 30.0 * v + f, v % 3 + 1) for v in range(count)],
        name,
    )


def test_thinning_keeps_one_in_k_deterministically() -> None:
    a, b = many_vehicles("a", 300), many_vehicles("b", 45)
    thinned = traffic_stats([a, b], thin=15, seed=3)
    assert thinned.scalars["vehicles"] == 300 / 15 + 45 / 15
    assert thinned.scalars["rows"] == 20 * (20 + 3)
    again = traffic_stats([a, b], thin=15, seed=3)
    np.testing.assert_array_equal(
        again.distributions["space_headway"], thinned.distributions["space_headway"]
    )
    other = traffic_stats([a, b], thin=15, seed=4)
    alone = traffic_stats([a], thin=15, seed=3)
    assert thinned.time_space is not None and other.time_space is not None
    assert alone.time_space is not None
    assert not np.array_equal(other.time_space.s, thinned.time_space.s)
    # per recording: a's subset does not depend on the other recordings
    np.testing.assert_array_equal(alone.time_space.s, thinned.time_space.s)
    assert traffic_stats([many_vehicles("c", 3)], thin=15).scalars["vehicles"] == 1


def test_empty_is_an_error() -> None:
    with pytest.raises(DataError, match="no rows"):
        traffic_stats([])


# -- readers and the command line ---------------------------------------------------------


def tracks_csv(path: Path, vehicles: int = 12, seconds: float = 30.0) -> Path:
    """A small tracks CSV: vehicles in 3 lanes at 10-20 m/s, one slowing down, 10 Hz."""
    rng = np.random.default_rng(0)
    lines = ["recording,vehicle_id,frame,x,y"]
    for v in range(1, vehicles + 1):
        lane = v % 3
        speed = rng.uniform(10.0, 20.0)
        start = int(rng.integers(0, 50))
        f = np.arange(start, start + int(seconds * HZ))
        t = (f - start) / HZ
        y = speed * t - (0.3 * t * t if v == 1 else 0.0) + 2.0 * v
        x = 1.85 + 3.7 * lane + rng.normal(0.0, 0.05, len(f))
        lines += [f"r1,{v},{a},{b:.4f},{c:.4f}" for a, b, c in zip(f, x, y, strict=True)]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.slow
def test_cli_json_and_out(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    csv = tracks_csv(tmp_path / "small.csv")
    base = ["stats", str(csv), "--source", "tracks", "--hz", "10"]
    assert main([*base, "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert set(report) == {"data", "against", "comparison"}
    assert report["against"] is None and report["comparison"] is None
    assert set(report["data"]["distributions"]) == set(DISTRIBUTIONS)
    assert set(report["data"]["scalars"]) == set(SCALARS)
    assert report["data"]["scalars"]["vehicles"] == 12
    assert set(report["data"]["distributions"]["speed"]) >= {"n", "p10", "p50", "p90"}

    out = tmp_path / "out"
    argv = [*base, "--against", str(csv), "--against-thin", "2", "--out", str(out)]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "| speed | m/s |" in text and "| lane_changes_per_vehicle_km |" in text
    for name in ("stats.json", "stats.md", "stats.png", "config.toml"):
        assert (out / name).is_file(), name
    written = json.loads((out / "stats.json").read_text())
    assert written["against"]["scalars"]["vehicles"] == 6
    assert set(written["comparison"]) == set(DISTRIBUTIONS) | set(SCALARS)
    # the KS distance of the file is scipy's on the two speed samples, the second thinned
    # to one vehicle in 2 (seed 0, as the command's default): a thinned sample differs
    data = load_recordings_for_stats(csv, source="tracks")
    ref = ks_2samp(
        traffic_stats(data).distributions["speed"],
        traffic_stats(data, thin=2).distributions["speed"],
    )
    assert ref.statistic > 0.01
    assert written["comparison"]["speed"]["ks"] == pytest.approx(ref.statistic, rel=1e-12)
    assert written["comparison"]["speed"]["p"] == pytest.approx(ref.pvalue, rel=1e-9)
    assert (out / "stats.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not [p for p in out.iterdir() if p.name.startswith(".")], "temporary file left"
    assert main([*base, "--against", str(csv), "--json"]) == 0
    same = json.loads(capsys.readouterr().out)["comparison"]
    assert same["speed"]["ks"] == 0.0 and same["rows"]["relative_error"] == 0.0


@pytest.mark.parametrize(
    "argv, expected",
    [
        (["stats", "{tmp}/missing.csv", "--source", "tracks"], "{tmp}/missing.csv: no such"),
        (["stats", "{tmp}/empty.csv", "--source", "tracks"], "{tmp}/empty.csv"),
        (["stats", "{tmp}/small.csv", "--source", "tracks", "--thin", "0"], "thin"),
        (["stats", "{tmp}/small.csv", "--source", "tracks", "--band-origin", "left"], "left"),
        (
            ["stats", "{tmp}/small.csv", "--source", "tracks", "--against", "{tmp}/nope"],
            "{tmp}/nope: no such",
        ),
        (["stats", "{tmp}/small.csv", "--source", "sumo"], "{tmp}/small.csv"),
    ],
)
def test_cli_bad_input_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], expected: str
) -> None:
    tracks_csv(tmp_path / "small.csv", vehicles=2)
    (tmp_path / "empty.csv").write_text("frame,vehicle_id,x,y\n")
    try:
        code = main([a.format(tmp=tmp_path) for a in argv])
    except SystemExit as exc:  # argparse's own checks (numbers out of range)
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err
    assert "sammp-ext stats: error: " in err
    assert expected.format(tmp=tmp_path) in err


def test_loader_errors(tmp_path: Path) -> None:
    csv = tracks_csv(tmp_path / "small.csv", vehicles=2)
    with pytest.raises(SammpError, match="data.source"):
        load_recordings_for_stats(csv, source="bogus")
    with pytest.raises(DataError, match="no such file"):
        load_recordings_for_stats(tmp_path / "nothing")
    (rec,) = load_recordings_for_stats(csv, source="tracks", units="ft")
    assert rec.tracks["y"].to_numpy().max() < 0.31 * 20.0 * 30.0 + 5


def test_cache_gives_the_raw_statistics(tmp_path: Path) -> None:
    csv = tracks_csv(tmp_path / "small.csv")
    cache = tmp_path / "cache"
    argv = ["prepare", "--source", "tracks", "--raw", str(csv), "--out", str(cache), "--quiet"]
    assert main(argv) == 0
    raw = traffic_stats(load_recordings_for_stats(csv, source="tracks"))
    (rec,) = load_recordings_for_stats(cache, source="ngsim")  # a cache: source not used
    assert rec.name == "r1" and rec.hz == 10.0 and rec.tracks["lane_id"].null_count > 0
    cached = traffic_stats([rec])
    assert cached.scalars == pytest.approx(raw.scalars, rel=1e-6)
    for name in DISTRIBUTIONS:
        a, b = raw.distributions[name], cached.distributions[name]
        assert len(a) == len(b), name
        tol = {"jerk": 1e-2, "acceleration": 1e-3}.get(name, 1e-4)  # float32 positions
        np.testing.assert_allclose(np.sort(b), np.sort(a), rtol=1e-4, atol=tol, err_msg=name)


@pytest.mark.slow
def test_real_us101_subset(shared_data: Path) -> None:
    """The shared real NGSIM US-101 subset: the traffic its README describes (congested
    peak, speeds 4.4 / 10.9 / 16.9 m/s at p10 / p50 / p90)."""
    path = shared_data / "ngsim" / "us101-partial" / "tracks.csv"
    if not path.is_file():
        pytest.skip(f"{path} not found (the shared US-101 subset)")
    stats = traffic_stats(load_recordings_for_stats(path, source="tracks"), name="us101")
    assert stats.scalars["rows"] == 214_267 and stats.scalars["vehicles"] == 370
    # oracle: the module doc's speed written again, one gap-free run of one vehicle at a
    # time: an 11-frame moving average of x and y (np.convolve), central differences over
    # 2 dt, only where the whole stencil lies in the run. The same arithmetic in another
    # order: equal to rounding (1e-9 m/s)
    rec = np.loadtxt(path, delimiter=",", skiprows=1, usecols=0, dtype=str)
    frame, vid, x, y = np.loadtxt(path, delimiter=",", skiprows=1, usecols=(1, 2, 3, 4)).T
    order = np.lexsort((frame, vid, np.unique(rec, return_inverse=True)[1]))
    frame, vid, x, y = frame[order], vid[order], x[order], y[order]
    cut = np.flatnonzero((np.diff(vid) != 0) | (np.diff(frame) != 1)) + 1
    window = np.ones(2 * HALF + 1) / (2 * HALF + 1)
    speeds = []
    for rx, ry in zip(np.split(x, cut), np.split(y, cut), strict=True):
        if len(rx) < 2 * HALF + 3:  # too short for one speed
            continue
        sx, sy = np.convolve(rx, window, "valid"), np.convolve(ry, window, "valid")
        speeds.append(np.hypot(sx[2:] - sx[:-2], sy[2:] - sy[:-2]) * HZ / 2)
    oracle = np.concatenate(speeds)
    np.testing.assert_allclose(np.sort(stats.distributions["speed"]), np.sort(oracle), atol=1e-9)
    # the README's figures (another speed estimate, given to one decimal): within 0.15 m/s
    np.testing.assert_allclose(stats.percentiles("speed"), (4.4, 10.9, 16.9), atol=0.15)
    p10, p50, p90 = stats.percentiles("acceleration")
    assert -2.0 < p10 < -0.5 and abs(p50) < 0.2 and 0.5 < p90 < 2.0
    assert 0.1 < stats.scalars["share_below_5_ms"] < 0.2
    assert 200 < stats.scalars["vehicle_km"] < 260  # 370 vehicles, a 640 m study area
    # one vehicle in 15 was kept: about 2 vehicles per scene, long headways
    assert stats.percentiles("vehicles_per_scene", (50,)) == (2.0,)
    assert stats.percentiles("space_headway", (50,))[0] > 50.0


@pytest.mark.slow
def test_sumo_folder_and_its_cache(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A simulation read raw (lane ids from SUMO, arc length on the reference line) and
    from the cache prepared from it give the same statistics."""
    sim, cache = tmp_path / "sim", tmp_path / "cache"
    argv = ["simulate", "--scenario", "merge", "--seconds", "40", "--seed", "3", "--out", str(sim)]
    assert main([*argv, "--quiet", "--set", "simulation.warmup_s=20"]) == 0
    assert main(["prepare", "--source", "sumo", "--raw", str(sim), "--out", str(cache)]) == 0
    (raw_rec,) = load_recordings_for_stats(sim, source="sumo")
    (cached_rec,) = load_recordings_for_stats(cache)
    assert raw_rec.reference_line is not None and cached_rec.reference_line is not None
    assert len(cached_rec.centerlines) == len(raw_rec.centerlines)
    raw, cached = traffic_stats([raw_rec]), traffic_stats([cached_rec])
    assert raw.params["lane_methods"] == cached.params["lane_methods"] == {raw_rec.name: "data"}
    assert cached.scalars == pytest.approx(raw.scalars, rel=1e-5)
    for name in ("speed", "space_headway", "vehicles_per_scene"):
        np.testing.assert_allclose(
            cached.percentiles(name), raw.percentiles(name), rtol=1e-4, err_msg=name
        )
    assert 15.0 < raw.percentiles("speed", (50,))[0] < 35.0  # free-flowing merge traffic
    capsys.readouterr()
