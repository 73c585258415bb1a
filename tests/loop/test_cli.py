"""The ``trunkslam`` command line: version, help texts, and output folders refused before any work."""

import argparse

import pytest

from trunkslam.cli import build_parser, main

def _subcommands(parser):
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return sub.choices


def test_version(capsys):
    import trunkslam

    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0, exc.value.code
    out = capsys.readouterr().out.strip()
    assert out == f"trunkslam {trunkslam.__version__}" == "trunkslam 0.1.0", out


def test_every_subcommand_has_a_description_and_every_option_a_help():
    parser = build_parser()
    commands = _subcommands(parser)
    assert {"run", "demo", "repeatability", "sweep", "simulate", "victoria", "scenes"} <= set(commands), commands
    missing = []
    for name, sub in commands.items():
        if not (sub.description or "").strip():
            missing.append((name, "description"))
        for action in sub._actions:
            if isinstance(action, argparse._HelpAction):
                continue
            opt = action.option_strings[-1] if action.option_strings else action.dest
            if not (action.help or "").strip() or action.help == argparse.SUPPRESS:
                missing.append((name, opt))
    for action in parser._actions:
        if action.option_strings and not (action.help or "").strip():
            missing.append(("trunkslam", action.option_strings[-1]))
    assert missing == [], f"without a description or help: {missing}"


def test_drop_border_trunks_help_says_what_it_drops():
    run = _subcommands(build_parser())["run"]
    (action,) = [a for a in run._actions if "--drop-border-trunks" in a.option_strings]
    assert action.help.startswith("real detectors: drop the trunks cut by the image border"), action.help



def test_max_detection_range_reaches_the_loop_and_is_checked():
    from trunkslam._closed_loop import LoopParams
    from trunkslam._loop_cli import _loop_params

    parser = build_parser()
    args = parser.parse_args(["run", "--out", "x", "--max-detection-range", "20"])
    p = _loop_params(args)
    assert p.max_detection_range_m == 20.0 == LoopParams.dense_stand().max_detection_range_m, p.max_detection_range_m
    assert _loop_params(parser.parse_args(["run", "--out", "x"])).max_detection_range_m is None
    with pytest.raises(ValueError, match="max_detection_range_m: expected None or a positive number of metres"):
        _loop_params(parser.parse_args(["run", "--out", "x", "--max-detection-range", "-3"]))

@pytest.fixture()
def blocker(tmp_path):
    f = tmp_path / "afile"
    f.write_text("not a folder")
    return f


@pytest.fixture()
def fake_run_dir(tmp_path):
    d = tmp_path / "simrun"
    d.mkdir()
    (d / "run.json").write_text("{}")
    return d


@pytest.mark.parametrize("argv", [
    ["run", "--scene", "park", "--frames", "2"],
    ["demo", "--frames", "2"],
    ["repeatability", "--scene", "park", "--frames", "2"],
])
def test_app_commands_refuse_bad_output_folders_first(argv, blocker, fake_run_dir, tmp_path, capsys,
                                                      monkeypatch):
    import sim

    def no_work(*a, **k):
        raise AssertionError("the output folder must be checked before the simulation starts")

    monkeypatch.setattr(sim, "simulate", no_work)
    cmd = argv[0]
    assert main([*argv, "--out", str(blocker)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (f"trunkslam {cmd}: error: --out: {blocker} is a file, not a folder; give the path of a "
                   f"folder (it is created if missing)"), err
    assert main([*argv, "--out", str(blocker / "sub")]) == 2
    err = capsys.readouterr().err.strip()
    assert f"--out: cannot create or write the folder {blocker / 'sub'}" in err, err
    assert "choose a folder you can write to" in err and "Errno" not in err, err
    assert main([*argv, "--out", str(fake_run_dir)]) == 2
    err = capsys.readouterr().err.strip()
    assert f"--out: {fake_run_dir} is a simulator run directory (it holds run.json)" in err, err
    assert sorted(p.name for p in fake_run_dir.iterdir()) == ["run.json"]


def test_sweep_refuses_a_file_as_output_folder(blocker, tmp_path, capsys):
    cfg = tmp_path / "sweep.toml"
    cfg.write_text('scenes = ["park"]\nseeds = [1]\nframes = 2\nsize = [64, 48]\n')
    assert main(["sweep", str(cfg), "--out", str(blocker)]) == 2
    err = capsys.readouterr().err
    assert f"--out: {blocker} is a file, not a folder" in err, err
    assert not (tmp_path / "runs").exists()


def test_check_output_dir_creates_the_folder(tmp_path):
    from scenes._outdir import check_output_dir

    out = check_output_dir(tmp_path / "a" / "b", "out_dir")
    assert out.is_dir() and list(out.iterdir()) == [], list(out.iterdir())
    with pytest.raises(ValueError, match=r"^out_dir: .* is a simulator run directory"):
        (out / "run.json").write_text("{}")
        check_output_dir(out, "out_dir")
    assert check_output_dir(out, "out_dir", refuse_run_dir=False) == out


def test_repeatability_command_titles_its_report_in_words(small_run, tmp_path, capsys):
    out = tmp_path / "rep"
    assert main(["repeatability", "--run", str(small_run.path), "--detector", "gabor", "--out", str(out),
                 "--quiet"]) == 0
    first = (out / "repeatability.md").read_text().splitlines()[0]
    want = f"# Repeatability of the gabor detector: scene testpark, seed {small_run.seed}, 40 frames"
    assert first == want, (first, want)
    assert (out / "repeatability.png").stat().st_size > 0


def test_loop_preset_dense_stand_gives_the_presets_settings():
    from trunkslam._closed_loop import LoopParams
    from trunkslam._loop_cli import _loop_params

    parser = build_parser()
    dense = _loop_params(parser.parse_args(["run", "--out", "x", "--loop-preset", "dense-stand"]))
    want = LoopParams.dense_stand()
    assert dense.max_detection_range_m == want.max_detection_range_m, (dense.max_detection_range_m,
                                                                      want.max_detection_range_m)
    assert dense.slam == want.slam, "--loop-preset dense-stand: the back ends' settings differ from the preset's"
    assert dense.detector_params == want.detector_params, "--loop-preset dense-stand: the detector differs from the preset's"
    got = (dense.resolve_min_sightings, dense.resolve_max_range_residual_m)
    assert got == (want.resolve_min_sightings, want.resolve_max_range_residual_m) == (8, 0.8), got
    default = _loop_params(parser.parse_args(["run", "--out", "x"]))
    assert default.slam == LoopParams().slam and default.max_detection_range_m is None
    assert default.resolve_min_sightings is None and default.resolve_max_range_residual_m is None
    assert default.detector_params == LoopParams().detector_params != want.detector_params, (
        "the default loop and the dense stand should differ in their detector (the search for the foot)")
    wider = _loop_params(parser.parse_args(["run", "--out", "x", "--loop-preset", "dense-stand",
                                            "--max-detection-range", "30"]))
    assert wider.max_detection_range_m == 30.0 and wider.slam == want.slam, wider.max_detection_range_m
    with pytest.raises(SystemExit):
        parser.parse_args(["run", "--out", "x", "--loop-preset", "sparse"])
