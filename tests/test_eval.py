"""Small versions of each Monte-Carlo scenario, and the properties of the runner."""

import json
import shlex

import numpy as np
import pytest

from roomhear_svc.cli import main
from roomhear_svc.montecarlo import evaluate, scenario_trial, trial_seed
from sim.room import Room

pytestmark = pytest.mark.slow


def strip(summary: dict) -> dict:
    """Everything but CPU times, which depend on the load, not on the trials."""
    s = json.loads(json.dumps(summary))
    for st in s["planners"].values():
        st.pop("compute_time_s")
    for r in s["rows"]:
        r.pop("compute_time_s")
        r["command"] = r["command"].split(" --room-file ")[0]
    return s


@pytest.mark.parametrize(
    ("scenario", "trials", "max_err_cm", "max_stops"),
    [
        ("fixed", 4, 0.1, 8),
        ("random", 4, 0.1, 8),
        ("polygon", 2, 0.5, 120),
        ("fixed3d", 3, 0.1, 8),
        ("random3d", 3, 0.1, 8),
        ("polygon3d", 1, 0.5, 120),
        ("real3d", 2, 1.0, 30),  # through transducers drawn per trial, in 40 dB of noise: within 1 cm
    ],
)
def test_small_scenarios_succeed_within_the_targets(tmp_path, scenario, trials, max_err_cm, max_stops):
    s = evaluate(scenario, trials, ["fast"], 3, tmp_path, jobs=1)
    st = s["planners"]["fast"]
    assert st["success_rate"] == 1.0 and st["wrong_successes"] == 0
    assert all(r["claimed"] and not r["wrong_success"] for r in s["rows"])
    key = "corner_error_cm" if scenario.startswith("polygon") else "dimension_error_cm"
    assert st[key]["max"] <= max_err_cm
    if scenario.endswith("3d"):  # the true height, from the room file the trial's command reruns
        assert st["height_error_cm"]["max"] <= 0.2
        assert all("--mic-height" in r["command"] for r in s["rows"])
    assert st["stops"]["max"] <= max_stops  # polygons: every obtuse corner is visited (planning.corners)
    assert (tmp_path / "errors.png").stat().st_size > 5000 and (tmp_path / "steps.png").stat().st_size > 5000


def test_a_3d_trial_at_48_khz_and_in_noise_runs_and_says_how_to_rerun_it(tmp_path):
    s = evaluate("noisy3d", 1, ["fast"], 2, tmp_path, jobs=1, fs=48_000.0)
    row = s["rows"][0]
    assert "--fs 48000" in row["command"] and "--snr 30.0" in row["command"] and s["fs_hz"] == 48_000.0
    room = json.loads((tmp_path / "rooms" / "noisy3d-0.json").read_text())
    assert 2.4 <= room["height"] <= 4.0 and set(room["materials"]) == {"walls", "floor", "ceiling"}
    rt60 = Room.from_dict(room).sabine_rt60()
    assert 0.3 <= rt60 <= 1.2


def test_the_paper_planner_runs_in_the_same_evaluation(tmp_path):
    s = evaluate("fixed", 2, ["paper", "fast"], 5, tmp_path, jobs=2)
    assert s["planners"]["paper"]["success_rate"] == 1.0 and s["planners"]["fast"]["success_rate"] == 1.0
    assert s["planners"]["fast"]["stops"]["mean"] < s["planners"]["paper"]["stops"]["mean"]


def test_noisy_scenario_draws_the_documented_errors():
    spec = scenario_trial("noisy", trial_seed(0, "noisy", 7))
    w, a = spec["world"], spec["audio"]
    assert a["snr_db"] == 30.0 and w["odometry_error_frac"] == 0.01 and w["mic_position_error_m"] == 0.001
    assert abs(w["c_true_m_s"] / 343.0 - 1) <= 0.01
    sides = Room.from_dict(w["room"]).side_lengths
    assert all(3.0 <= x <= 10.0 for x in sides)


def test_real3d_draws_a_loudspeaker_and_four_capsules_of_one_type_per_trial():
    specs = [scenario_trial("real3d", trial_seed(0, "real3d", i)) for i in range(3)]
    assert specs[0] == scenario_trial("real3d", trial_seed(0, "real3d", 0))  # seeded
    for spec in specs:
        w = spec["world"]
        assert spec["audio"]["snr_db"] == 40.0 and set(w["loudspeaker"]) == {"model"}
        spk = w["loudspeaker"]["model"]
        assert 60 <= spk["band_hz"][0] <= 250 and 8_000 <= spk["band_hz"][1] <= 16_000
        caps = [m["model"] for m in w["microphones"]]
        assert len(caps) == 4 and len({tuple(c["band_hz"]) for c in caps}) == 1  # one type ...
        assert len({c["resonance_hz"] for c in caps}) > 1  # ... its units not alike
    assert specs[0]["world"]["loudspeaker"] != specs[1]["world"]["loudspeaker"]


def test_polygon_rooms_are_convex_with_5_or_6_walls_and_the_right_area():
    for i in range(20):
        spec = scenario_trial("polygon", trial_seed(1, "polygon", i))
        room = Room.from_dict(spec["world"]["room"])
        assert room.is_convex and room.n_walls in (5, 6) and 15.0 - 1e-6 <= room.area <= 60.0 + 1e-6


def test_jobs_1_and_2_give_identical_summaries(tmp_path):
    a = evaluate("random", 4, ["fast"], 11, tmp_path / "a", jobs=1)
    b = evaluate("random", 4, ["fast"], 11, tmp_path / "b", jobs=2)
    assert strip(a) == strip(b)


def test_resume_keeps_finished_trials(tmp_path):
    full = evaluate("fixed", 3, ["fast"], 2, tmp_path / "full", jobs=1)
    part = tmp_path / "part"
    evaluate("fixed", 2, ["fast"], 2, part, jobs=1)
    lines = (part / "trials.jsonl").read_text().splitlines()
    (part / "trials.jsonl").write_text("\n".join(lines) + '\n{"cut short')  # an interrupted write
    resumed = evaluate("fixed", 3, ["fast"], 2, part, jobs=1, resume=True)
    kept = (part / "trials.jsonl").read_text().splitlines()
    assert len(kept) == 3 and all(json.loads(x) for x in kept)  # 2 kept, the torn line dropped, 1 new
    assert strip(resumed) == strip(full)


def test_a_dask_cluster_gives_the_same_numbers(tmp_path):
    import distributed

    local = evaluate("fixed", 2, ["fast"], 9, tmp_path / "local", jobs=1)
    with (
        distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cl,
        distributed.Client(cl) as client,
    ):
        remote = evaluate("fixed", 2, ["fast"], 9, tmp_path / "dask", executor=client.get_executor())
    assert strip(remote) == strip(local)


@pytest.mark.parametrize("scenario", ["random", "noisy", "real3d"])  # the world's errors; its transducers
def test_a_row_reruns_alone_with_roomhear_mission(tmp_path, capsys, scenario):
    s = evaluate(scenario, 1, ["fast"], 4, tmp_path, jobs=1)
    row = s["rows"][0]
    args = shlex.split(row["command"])[1:] + ["--out", str(tmp_path / "again.json")]
    assert main(args) == (0 if row["claimed"] else 1)  # a mission that ended unresolved exits 1, alone too
    again = json.loads((tmp_path / "again.json").read_text())
    assert again["stops"] == row["stops"] and again["measurements"] == row["measurements"]
    assert again["reason"] == row["reason"]
    if row["success"]:
        assert [e * 100 for e in again["errors"]["side_error_m"]] == pytest.approx(row["side_error_cm"])


def test_eval_refuses_bad_options(capsys, tmp_path):
    assert main(["eval", "--scenario", "moon", "--out", str(tmp_path)]) == 2
    assert "--scenario" in capsys.readouterr().err
    assert main(["eval", "--scenario", "fixed", "--trials", "0", "--out", str(tmp_path)]) == 2
    assert "--trials" in capsys.readouterr().err


def test_a_success_with_a_wrong_shape_or_a_corner_or_height_5_cm_off_is_counted_as_a_wrong_success():
    from roomhear_svc.montecarlo import wrong_success

    said = {"reason": "room closed: every wall meets two others (Theorem 1)", "height_error_cm": None}
    assert not wrong_success({**said, "success": True, "corner_error_cm": [0.1, 4.9]})
    assert wrong_success({**said, "success": True, "corner_error_cm": [0.1, 13.6]})  # polygon3d trial 67, v0.2
    assert wrong_success({**said, "success": True, "corner_error_cm": [0.1], "height_error_cm": 70.4})
    assert wrong_success({**said, "success": False, "corner_error_cm": []})  # said so, with a wrong shape
    assert not wrong_success({"reason": "room not closed: ...", "success": False, "corner_error_cm": []})
    assert wrong_success({"wrong_success": True, "reason": "", "success": False, "corner_error_cm": []})


def test_a_floor_plans_edges_on_one_line_are_matched_by_where_they_lie():
    """A floor plan with a notch in its left wall: two edges on x = 0, 1.51 and 3.67 m long. Mapped
    exactly, every side is right (matched by their line alone the two could swap, 2.2 m off)."""
    from roomhear_svc.evaluation import errors

    room = np.array([[0, 0], [8.5, 0], [8.5, 6.9], [0, 6.9], [0, 5.4], [4.0, 5.4], [4.0, 3.7], [0, 3.7]], float)
    room -= [2.0, 2.0]  # in the start frame: the robot (the origin) inside
    for k in range(len(room)):  # the map's corners may start anywhere round the room
        err = errors(np.roll(room, k, axis=0) + 1e-4, np.roll(room, 1, axis=0))
        assert err["shape_correct"] and max(err["side_error_m"]) < 1e-6, k


def test_furnished3d_draws_furniture_inside_the_room_apart_and_along_its_walls():
    from sim.room import Room

    for i in range(30):
        spec = scenario_trial("furnished3d", trial_seed(0, "furnished3d", i))
        room = Room.from_dict(spec["world"]["room"])  # refused if a piece were outside or above the ceiling
        assert 1 <= len(room.furniture) <= 4 and set(spec["world"]) >= {"loudspeaker", "microphones"}
        boxes = [p.footprint() for p in room.furniture]
        for k, a in enumerate(boxes):
            for b in boxes[k + 1 :]:  # axis-aligned footprints at least 0.1 m apart
                gap = max(b[:, 0].min() - a[:, 0].max(), a[:, 0].min() - b[:, 0].max(),
                          b[:, 1].min() - a[:, 1].max(), a[:, 1].min() - b[:, 1].max())  # fmt: skip
                assert gap >= 0.1 - 1e-9
        for p, fp in zip(room.furniture, boxes, strict=True):
            wall_gap = float(room.distance_to_walls(fp).min())
            assert wall_gap <= 0.03 + 1e-9 if p.kind == "box" else wall_gap >= 0.6 - 1e-9
