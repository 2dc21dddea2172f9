"""Noise and drift: the noise floor read off a RIR, sweeps averaged, odometry corrected on walls."""

from __future__ import annotations

import math

import numpy as np
import pytest

from roomhear_svc.config import MissionConfig
from roomhear_svc.contracts.messages import MeasureRequest
from roomhear_svc.estimation import noise
from roomhear_svc.estimation.array import array_fit, speed_of_sound
from roomhear_svc.inprocess import sim_rig
from roomhear_svc.mission import run_mission

RECT = {"corners": [[0, 0], [8, 0], [8, 6], [0, 6]]}


def level(rig) -> float | None:
    m = rig.audio.measure(MeasureRequest(rir_length_s=0.1))
    return noise.level_db(m.rirs, m.mics_m, m.fs_hz, m.t0_s, 343.0)


def rig_at(ext: float, snr_db: float | None, **world: object):
    rig = sim_rig({"room": RECT, "seed": 3, "engine": "fast", **world}, {"fidelity": "rir", "snr_db": snr_db})
    rig.world.set_arms(0.2, np.full(4, ext))
    return rig


@pytest.mark.parametrize("snr_db", [20.0, 30.0, 45.0])
def test_the_noise_level_is_read_before_the_direct_path(snr_db):
    """The sim adds noise at ``snr_db`` below each direct peak: 1 m reference = snr + 20 log10(0.5) at 0.5 m."""
    rig = rig_at(0.5, snr_db)
    got = [level(rig) for _ in range(8)]
    assert np.median(got) == pytest.approx(snr_db + 20 * math.log10(0.5), abs=1.0)


def test_a_clean_rir_needs_no_repeat_and_a_short_arm_gives_no_window():
    clean = rig_at(0.5, None)
    assert noise.repeats(level(clean), 36.0, 16) == 1
    short = rig_at(0.1, 30.0)
    assert level(short) is None
    assert noise.repeats(None, 36.0, 16) == 1
    assert noise.repeats(24.0, 36.0, 16) == 16 and noise.repeats(33.0, 36.0, 16) == 2


def test_a_sweep_repeated_in_place_hears_the_same_room_and_only_new_noise():
    rig = rig_at(0.5, None)
    a, b = rig.world.render(0.1)[0], rig.world.render(0.1)[0]
    assert np.array_equal(a, b)  # the statistical tail belongs to the room, not to the sweep
    assert not a.flags.writeable  # reused for the next sweep in place: nobody may write into it
    rig.world.set_arms(0.4, np.full(4, 0.5))
    assert not np.array_equal(a, rig.world.render(0.1)[0])


def test_sweeps_averaged_in_one_request_are_the_mean_of_the_same_sweeps_asked_for_one_at_a_time():
    """``fidelity = "sweep"`` records each sweep (its own noise, seeded as if asked for alone) and
    averages the recordings: the same as four requests averaged by the caller, to rounding."""

    def rig():
        r = sim_rig({"room": RECT, "seed": 3, "engine": "fast"}, {"fidelity": "sweep", "snr_db": 10.0})
        r.world.set_arms(0.2, np.full(4, 0.5))
        return r

    one, many = rig(), rig()
    together = one.audio.measure(MeasureRequest(rir_length_s=0.05, averages=4))
    alone = [many.audio.measure(MeasureRequest(rir_length_s=0.05)) for _ in range(4)]
    assert together.averages == 4 and all(m.averages == 1 for m in alone)
    assert one.world.renders == many.world.renders == 4  # the world counts each sweep as heard
    mean = np.mean([m.rirs for m in alone], axis=0)
    assert np.allclose(together.rirs, mean, rtol=0, atol=1e-12 * np.max(np.abs(mean)))
    assert not np.allclose(together.rirs, alone[0].rirs, rtol=0, atol=1e-3 * np.max(np.abs(mean)))


@pytest.mark.parametrize("averages", [1, 4, 16])
def test_rir_fidelity_draws_the_noise_of_averaged_sweeps_at_once(averages):
    """The mean of n sweeps' independent white noise is white with sigma / sqrt(n): checked against the
    world's noise-free RIRs and direct peaks (38 400 samples: the RMS to ~0.4 %)."""
    rig = rig_at(0.5, 30.0)
    m = rig.audio.measure(MeasureRequest(rir_length_s=0.1, averages=averages))
    clean, peak = rig.world.render(0.1)
    sigma = np.std(m.rirs - clean, axis=1)
    want = peak / 10 ** (30.0 / 20) / math.sqrt(averages)
    assert m.averages == averages
    assert sigma == pytest.approx(want, rel=0.04)


def test_an_averages_count_out_of_range_is_refused_by_name():
    for bad in (0, 65):
        with pytest.raises(ValueError, match="averages"):
            MeasureRequest(rir_length_s=0.1, averages=bad)


def test_noisy_scans_average_sweeps_and_clean_ones_do_not():
    """One batch of three orientations: 3 sweeps in a clean room; at 30 dB (24 dB re 1 m, 12 dB short of
    the 36 dB wanted) about 16 each, the noise estimate being good to ~1 dB. Before them, one sweep at
    the shortest extension for the speed of sound (its direct path leaves no quiet window to read the
    noise in, so it is not repeated)."""
    cfg = MissionConfig(seed=3, planner="fast", max_stops=1, rotations=3)
    clean, noisy = rig_at(0.5, None), rig_at(0.5, 30.0)
    assert run_mission(clean.base, clean.arms, clean.audio, cfg)["measurements"] == 1 + 3
    assert 1 + 3 * 12 <= run_mission(noisy.base, noisy.arms, noisy.audio, cfg)["measurements"] <= 1 + 3 * 16


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 4])
def test_fast_corrects_odometry_drift_on_the_walls_it_hears_again(seed):
    """2 % of distance and 2 degrees per metre: uncorrected, these seeds never close (views of a wall
    from three stops disagree by more than the confirmation tolerance); corrected, the map is exact."""
    world = {
        "room": RECT,
        "seed": seed,
        "engine": "fast",
        "odometry_error_frac": 0.02,
        "odometry_heading_error_rad_per_m": math.radians(2.0),
    }
    rig = sim_rig(world, {"fidelity": "rir", "snr_db": None})
    res = run_mission(rig.base, rig.arms, rig.audio, MissionConfig(seed=seed, planner="fast"), truth=rig.world.truth())
    assert res["success"], res["reason"]
    assert res["errors"]["shape_correct"]
    assert max(res["errors"]["side_error_m"]) < 1e-3
    odo = np.array(res["trajectory"][-1])
    w = rig.world
    drift = math.remainder(odo[2] - (w.pose[2] - w.start_pose[2]), 2 * math.pi)
    assert abs(drift) > math.radians(0.5)  # the odometry's heading did drift from the true one: correction needed


@pytest.mark.parametrize("latency_us", [0.0, 20.0])
def test_the_speed_of_sound_is_fitted_beside_each_microphones_offset_along_its_arm(latency_us):
    """Capsules up to 1 mm off their places on the arms (the offsets turn with the arms), and a rig whose
    transducers delay every arrival (``latency_us``): the median of d / toa keeps a bias of ~0.1 % (1.3 %
    at 20 us); one sweep at the shortest extension beside the scan at 0.5 m separates c (a few parts in
    1e5: 0.3 mm over a 9 m wall) from the latency and the offsets along the arms. What is common to the
    four offsets no direct path can tell from a latency: it goes with the latency where one is fitted (under
    5 us none is: the offsets keep it), their differences to 0.05 mm either way; the offsets across the arms
    change no direct path and are left at zero."""
    rng = np.random.default_rng(7)
    c_true = 345.1
    along, across = rng.uniform(-1e-3, 1e-3, size=(2, 4))
    rows = []
    for ext, rots in ((0.1, [0.0]), (0.5, np.radians(np.arange(0, 90, 7.5)))):
        for rot in rots:
            for m in range(4):
                u = np.array([math.cos(rot + m * math.pi / 2), math.sin(rot + m * math.pi / 2)])
                true = (ext + along[m]) * u + across[m] * np.array([-u[1], u[0]])
                t = np.linalg.norm(true) / c_true + latency_us * 1e-6 + rng.normal(0, 2e-8)
                rows.append([ext, *u, m, t])
    median = float(np.median([r[0] / r[4] for r in rows]))
    fit = array_fit(rows)
    assert fit is not None
    assert abs(fit.c_m_s / c_true - 1) < 3e-5 < abs(median / c_true - 1)
    got = np.array([fit.along_m[m] for m in range(4)])
    assert got - got.mean() == pytest.approx(along - along.mean(), abs=5e-5)
    assert fit.latency_s + got.mean() / c_true == pytest.approx(latency_us * 1e-6 + along.mean() / c_true, abs=2e-8)
    nominal = np.array([[0.5, 0.0], [0.0, 0.5], [-0.5, 0.0], [0.0, -0.5]])
    ranged = np.linalg.norm(fit.corrected(nominal), axis=1) + fit.latency_s * fit.c_m_s  # what a path's time says
    assert ranged == pytest.approx(0.5 + along + latency_us * 1e-6 * c_true, abs=5e-5)
    without = array_fit(rows[4:])  # the scan alone: c and the mean offset are one unknown
    assert without is not None and abs(without.c_m_s / c_true - 1) > 10 * abs(fit.c_m_s / c_true - 1)
    assert speed_of_sound(rows[:8]) == pytest.approx(float(np.median([r[0] / r[4] for r in rows[:8]])))
    assert speed_of_sound([]) is None


def test_a_microphones_mounting_error_turns_with_its_arm():
    rig = rig_at(0.5, None, mic_position_error_m=0.001)
    w = rig.world
    for rot in (0.0, 0.7, 2.0):
        w.set_arms(rot, np.full(4, 0.5))
        c, s = math.cos(w.pose[2]), math.sin(w.pose[2])
        rel = (w.mic_positions() - w.pose[:2]) @ np.array([[c, -s], [s, c]])  # robot frame
        for m in range(4):
            u = np.array([math.cos(rot + m * math.pi / 2), math.sin(rot + m * math.pi / 2)])
            err = rel[m] - 0.5 * u
            assert err @ u == pytest.approx(w.mic_error[m, 0], abs=1e-12)  # along the arm
            assert err @ np.array([-u[1], u[0]]) == pytest.approx(w.mic_error[m, 1], abs=1e-12)  # across it


@pytest.mark.slow
def test_a_noisy_room_is_mapped_through_noise_drift_offsets_and_a_wrong_speed_of_sound():
    """The noisy scenario's errors in the 6 x 5 m room, seeds 0-4 (the rates over 200 random rooms
    are the README's benchmark): every mission closes with the true shape, every side within 2 cm
    (drift along a wall no stop could re-measure stays in its offset), most far better."""
    sides = []
    for seed in range(5):
        world = {
            "room": {"corners": [[0, 0], [6, 0], [6, 5], [0, 5]]},
            "seed": seed,
            "engine": "fast",
            "odometry_error_frac": 0.01,
            "odometry_heading_error_rad_per_m": math.radians(0.5),
            "mic_position_error_m": 0.001,
            "c_true_m_s": 343.0 * 1.008,
        }
        rig = sim_rig(world, {"fidelity": "rir", "snr_db": 30.0})
        cfg = MissionConfig(seed=seed, planner="fast")
        res = run_mission(rig.base, rig.arms, rig.audio, cfg, truth=rig.world.truth())
        assert res["success"] and res["errors"]["shape_correct"], (seed, res["reason"])
        assert res["c_m_s"] == pytest.approx(343.0 * 1.008, rel=3e-4)
        sides += res["errors"]["side_error_m"]
    assert max(sides) < 0.02 and float(np.median(sides)) < 0.005


def _poses_against_the_truth(world_errors: dict[str, float], spec: dict[str, float], seed: int):
    """A fast mission; at every observation, the planner's pose, the base's odometry and the true pose,
    all in the start frame (the truth from the simulator)."""
    from roomhear_svc.geometry import unrotate

    world = {"room": {"corners": [[0, 0], [7, 0], [7, 5], [0, 5]]}, "seed": seed, "engine": "fast", **world_errors}
    rig = sim_rig(world, {"fidelity": "rir", "snr_db": 40.0})
    rows = []

    def watch(planner, _log):
        w = rig.world
        d = w.pose[:2] - w.start_pose[:2]
        odo = rig.base.pose()
        rows.append(
            (planner.pose[:2].copy(), np.array([odo.x_m, odo.y_m]), np.array(unrotate(d[0], d[1], w.start_pose[2])))
        )

    cfg = MissionConfig(planner="fast", seed=seed, **spec)
    res = run_mission(rig.base, rig.arms, rig.audio, cfg, truth=rig.world.truth(), observer=watch)
    return res, rows


@pytest.mark.slow
def test_with_exact_odometry_the_planner_never_moves_its_pose_off_it():
    """No drift in the world and none in the spec: no wall heard again, young or not, may move the pose
    (a stray image matched to a wall would walk the map)."""
    res, rows = _poses_against_the_truth({}, {}, 1)
    assert res["success"]
    for planner, odo, true in rows:
        assert np.array_equal(planner, odo)
        assert np.linalg.norm(odo - true) < 1e-9


def test_an_open_room_without_progress_goes_back_to_the_young_wall_it_heard():
    """A far wall heard once, from the one place where its echo stood out of the noise: the goal is
    beside that place along the wall, no farther than 2 m from it (a stray heard long ago, or a wall
    heard from three places, is not)."""
    from roomhear_svc.estimation.walls import Wall
    from roomhear_svc.planning.fast import YOUNG_RECENT_STOPS, FastPlanner, Track

    p = FastPlanner(MissionConfig(planner="fast"))
    far = Wall(math.pi, 4.0, support=3)  # x = -4, heard from (-0.5, 0) at stop 6
    p.tracks = [Track([(6, far)], [np.array([-0.5, 0.0])], [3.0])]
    p.stop_no = 8
    assert p._follow_young() == pytest.approx([-2.0, -0.3])  # 2 m from it, beside the place it was heard
    p.stop_no = 6 + YOUNG_RECENT_STOPS + 1
    assert p._follow_young() is None
    p.stop_no = 8
    p.tracks[0] = Track([(s, far) for s in (4, 5, 6)], [np.array([x, 0.0]) for x in (-1.5, -2.0, -2.5)], [0, 1, 2])
    assert p._follow_young() is None


def test_a_candidate_not_heard_again_from_beside_where_it_was_heard_is_a_stray_and_closes_nothing():
    """An echo heard once that cuts a closed room open (in noise, a higher order's image can pass as a
    wall's): the robot listens beside where it was heard, alternately either way along it and farther;
    after four stops that did not hear it, it no longer holds the room open. Heard again, it would."""
    from roomhear_svc.estimation.walls import Wall
    from roomhear_svc.planning.base import Heard
    from roomhear_svc.planning.fast import FOLLOW_TRIES, FastPlanner, Track

    p = FastPlanner(MissionConfig(planner="fast"))
    box = [Wall(0.0, 3.0), Wall(math.pi / 2, 2.0), Wall(math.pi, 3.0), Wall(-math.pi / 2, 2.0)]
    places = [np.array([x, y]) for x, y in ((0.0, 0.0), (0.5, 0.0), (0.0, 0.5))]
    p.tracks = [Track([(s, w) for s in (1, 2, 3)], places, [0.0, 0.5, 1.0]) for w in box]
    cut = Wall(math.pi / 4, 2.5, support=3)  # cuts the corner (3, 2) off, heard from the origin at stop 3
    p.tracks.append(Track([(3, cut)], [np.zeros(2)], [1.0]))
    mics = 0.3 * np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
    p.map.examined.append(Heard(3, 5.0 * cut.normal, np.zeros(2), mics, cut, 3))
    p.stop_no = 3
    p._confirm()
    assert p.map.polygon is not None and len(p.map.open_candidates(*p._tols())) == 1

    tangent = np.array([-cut.normal[1], cut.normal[0]])
    goals = []
    for _ in range(FOLLOW_TRIES):
        goal = p._follow_candidate()
        assert goal is not None
        goals.append(float(goal @ tangent))
        assert float(goal @ cut.normal) == pytest.approx(0.0)  # beside the place it was heard from
        p.stop_no += 1  # the stop there: the candidate not heard
        p.pose = np.array([goal[0], goal[1], 0.0])
        p._count_miss()
    assert np.sign(goals) == pytest.approx([1, -1, 1, -1]) and np.abs(goals) == pytest.approx([0.3, 0.6, 0.9, 1.2])
    assert p._follow_candidate() is None and p.map.open_candidates(*p._tols()) == []

    p.stop_no += 1  # heard again (from elsewhere): a candidate again, the room open again
    p.pose = np.array([0.5, -0.5, 0.0])
    p._add_view(Wall(math.pi / 4, 2.5, support=3))
    p._count_miss()
    assert p.map.open_candidates(*p._tols()) != [] and p._follow_candidate() is not None


def test_in_a_corridor_two_parallel_walls_correct_the_heading_and_the_position_across_them():
    """Two walls seen again, parallel (a corridor, or a long room's near sides): they fix the heading
    and the position across them, not along them. A solve that took the two for a full-rank pair had
    an along-wall shift of metres, refused as a wrong match, and the heading drift stayed uncorrected."""
    from roomhear_svc.estimation.walls import canonical, to_local
    from roomhear_svc.planning.fast import FastPlanner, Track

    walls = [canonical(np.array([0.0, 1.0]), 1.2), canonical(np.array([0.0, -1.0]), 2.3)]
    # the far side a hair off parallel, as a room's is: the degeneracy is numerical, not exact
    walls[1] = canonical(np.array([math.sin(1e-4), -math.cos(1e-4)]), 2.3)
    pl = FastPlanner(MissionConfig(seed=0, planner="fast"))
    places = [np.array([x, 0.0]) for x in (0.0, 0.5, 1.0)]
    pl.tracks = [Track([(s + 1, w) for s in range(3)], list(places), [0.0, 0.5, 1.0]) for w in walls]
    pl.stop_no, pl.driven_m = 4, 2.0
    pl.map.stops = [np.zeros(3)]
    true_pose = np.array([1.5, 0.3, 0.0])
    believed = true_pose + np.array([0.012, 0.004, math.radians(0.4)])
    pl.pose = believed.copy()
    pl._relocalise(believed, [(None, to_local(w, true_pose)) for w in walls])
    assert abs(pl.pose[2] - true_pose[2]) < math.radians(0.01)
    assert abs(pl.pose[1] - true_pose[1]) < 1e-3  # across the walls: corrected
    assert abs(pl.pose[0] - believed[0]) < 0.01  # along them nothing is known: not moved far
