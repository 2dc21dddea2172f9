import json

from roomhear_svc.cli import main


def test_help_lists_the_subcommands(capsys):
    assert main([]) == 0
    out = capsys.readouterr().out
    for cmd in ("measure", "mission", "locate"):
        assert cmd in out


def test_mission_writes_the_documented_result_and_a_picture(tmp_path, capsys):
    out, png = tmp_path / "r.json", tmp_path / "map.png"
    rc = main(["mission", "--room", "6x5", "--seed", "4", "--fidelity", "rir", "--out", str(out), "--plot", str(png)])
    assert rc == 0
    res = json.loads(out.read_text())
    for key in [
        "schema",
        "success",
        "stops",
        "measurements",
        "path_length_m",
        "rig_time_s",
        "compute_time_s",
        "corners",
        "walls",
        "dimensions",
        "trajectory",
        "truth",
        "errors",
    ]:
        assert key in res
    assert res["schema"] == "roomhear.mission/2"
    assert isinstance(res["measurements"], int)
    assert res["measurements"] >= 36 * res["stops"]
    assert all("confirmations" in w and len(w["confirmations"]) == 3 for w in res["walls"])
    assert png.stat().st_size > 10_000
    assert capsys.readouterr().out.count("stop ") >= res["stops"]


def test_measure_prints_toas_and_draws(tmp_path, capsys):
    png = tmp_path / "rirs.png"
    assert main(["measure", "--start", "2,1.5", "--heading", "10", "--fidelity", "rir", "--plot", str(png)]) == 0
    out = capsys.readouterr().out
    assert out.count("direct path") == 4 and "missed" not in out
    assert png.stat().st_size > 10_000


def test_bad_options_are_refused_with_the_option_named(capsys):
    assert main(["mission", "--room", "6by5"]) == 2
    assert "--room" in capsys.readouterr().err
    assert main(["measure", "--start", "9,1"]) == 2
    assert "start" in capsys.readouterr().err
    assert main(["measure", "--extension", "0.7"]) == 2
    assert "--extension: " in capsys.readouterr().err
    for argv, option in (
        (["--room", "6x5x3", "--loudspeaker", "perfect"], "--loudspeaker: ideal, FILE.npz or a JSON object"),
        (["--room", "6x5x3", "--loudspeaker", '{"model": {"band_hz": [500, 100]}}'], "loudspeaker.model.band_hz: "),
        (["--room", "6x5x3", "--microphones", '{"model": {"bnd": 3}}'], "microphones[0].model: unknown field 'bnd'"),
        (["--room", "6x5x3", "--microphones", "{bad"], "--microphones: not JSON"),
    ):
        assert main(["mission", *argv]) == 2
        err = capsys.readouterr().err
        assert option in err and "Traceback" not in err, err
    for argv, option in ((["--snr", "-100"], "--snr: "), (["--max-stops", "0"], "--max-stops: ")):
        assert main(["mission", *argv]) == 2
        err = capsys.readouterr().err
        assert option in err and "pydantic" not in err and "validation error" not in err, err
