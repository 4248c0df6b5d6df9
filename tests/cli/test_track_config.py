"""The configuration objects (:mod:`optivib.config`) and ``optivib track --config``."""

from __future__ import annotations

import json
from pathlib import Path

import click
import pytest
import yaml

from optivib import OptivibError
from optivib.cli._measure_options import config_from_options
from optivib.cli._track import track as track_command
from optivib.cli.main import main
from optivib.config import CircleOptions, MeasureConfig, TargetConfig, load_config
from optivib.synth import CheckerboardTarget, Scene, sinusoid, write_video


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    sc = Scene((120, 160), (CheckerboardTarget((80.3, 60.2), square_px=16.0,
                                               trajectory=sinusoid((0.5, 0.3), (2.0, 3.1))),),
               n_frames=40, fps_hz=50.0, noise_sigma=2.0, blur_sigma_px=0.8, seed=3)
    return Path(write_video(sc, tmp_path_factory.mktemp("v") / "clip.mkv", codec="ffv1", pix_fmt="gray"))


def _cli_config(args):
    """The configuration ``optivib track ARGS`` would run, built as the command builds it."""
    ctx = track_command.make_context("track", ["clip.mkv", "-o", "out", *args])
    p = dict(ctx.params)
    config_path = p.pop("config_path")
    p.pop("video"), p.pop("outdir"), p.pop("workers"), p.pop("scheduler")
    return config_from_options(ctx, config_path, p)


def _run(args, capsys):
    code = main(args)
    out, err = capsys.readouterr()
    return code, out, err


def test_round_trip_through_a_plain_mapping():
    cfg = MeasureConfig().updated({"target": {"type": "circle", "roi": [[1, 2, 30, 40], [50, 2, 30, 40]],
                                              "name": ["a", "b"], "references": ["b"]},
                                   "circle": {"threshold": 90, "polarity": "bright"},
                                   "scale": {"distance_m": 31.4, "arcsec_per_px": 1.96}})
    d = cfg.to_dict()
    assert json.loads(json.dumps(d)) == d  # JSON- and YAML-ready
    assert MeasureConfig.from_dict(d) == cfg
    assert cfg.target.roi == ((1.0, 2.0, 30.0, 40.0), (50.0, 2.0, 30.0, 40.0)) and cfg.circle.threshold == 90.0


def test_the_command_line_defaults_are_the_configuration_defaults():
    # one source of truth: a command line that gives only what a checkerboard needs is the default
    # configuration with that board, field by field
    assert _cli_config(["--board", "3x3"]) == MeasureConfig(target=TargetConfig(board=(3, 3)))
    cfg = _cli_config(["--target", "circle", "--min-diameter", "8", "--fb-threshold", "0.7"])
    assert cfg.circle == CircleOptions(min_diameter_px=8.0)
    assert cfg.checkerboard.fb_threshold_px == 0.7 and cfg.features.fb_threshold_px == 0.7


def test_options_on_the_command_line_override_the_file(tmp_path):
    f = tmp_path / "run.yaml"
    f.write_text("target: {board: 3x3, square_mm: 20}\ninput: {stop: 30, fps_hz: 25}\n")
    cfg = _cli_config(["--config", str(f), "--stop", "12"])
    assert cfg.input.stop == 12 and cfg.input.fps_hz == 25.0 and cfg.target.square_mm == 20.0
    assert cfg.target.board == (3, 3)


@pytest.mark.parametrize("text, needle", [
    ("targte: {board: 3x3}\n", "unknown section 'targte'"),
    ("target: {bord: 3x3}\n", "unknown key target.bord"),
    ("target: {board: 3x3, square_mm: -2}\n", "target.square_mm (--square): expected a number > 0, got -2"),
    ("target: {board: three}\n", "--board 'three'"),
    ("target: {type: circle}\ncircle: {edges: fuzzy}\n", "circle.edges (--edges): expected one of subpixel, pixel"),
    ("input: {start: 1.5}\ntarget: {board: 3x3}\n", "input.start (--start): expected an integer"),
    ("target: [3, 3]\n", "target: expected a mapping of keys"),
    ("- 1\n- 2\n", "expected a mapping of sections"),
    ("target: {board: 3x3\n", "cannot read the configuration"),
])
def test_bad_configuration_file_is_one_line_naming_file_and_key(text, needle, video, tmp_path, capsys):
    f = tmp_path / "bad.yaml"
    f.write_text(text)
    out = tmp_path / "out"
    code, _, err = _run(["-q", "track", str(video), "--config", str(f), "-o", str(out)], capsys)
    assert code == 1, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err
    assert "bad.yaml" in lines[0] and needle in lines[0], lines[0]
    assert not out.exists()  # checked before anything is created


def test_rules_that_tie_options_together_name_the_key():
    with pytest.raises(OptivibError, match=r"--board COLSxROWS is required.*\[target.board\]"):
        MeasureConfig().validate()
    with pytest.raises(OptivibError, match=r"below --min-diameter 9 \[circle.max_diameter_px\]"):
        MeasureConfig().updated({"target": {"type": "circle"},
                                 "circle": {"min_diameter_px": 9, "max_diameter_px": 5}}).validate()
    with pytest.raises(OptivibError, match=r"need --station"):
        MeasureConfig().updated({"target": {"board": "3x3"}, "station": {"time_offset_s": 2.0}}).validate()
    with pytest.raises(click.exceptions.NoSuchOption):
        _cli_config(["--no-such-option"])


def test_run_json_fed_back_reproduces_the_run(video, tmp_path, capsys):
    code, _, err = _run(["-q", "track", str(video), "--board", "3x3", "--scale", "0.5", "--template-frames", "5",
                         "--stop", "30", "-o", str(tmp_path / "a")], capsys)
    assert code == 0, err
    run = json.loads((tmp_path / "a" / "run.json").read_text())
    assert run["config"]["target"]["board"] == [3, 3] and run["config"]["checkerboard"]["template_frames"] == 5
    assert run["config"]["scale"]["mm_per_px"] == 0.5 and run["config"]["input"]["stop"] == 30
    assert load_config(tmp_path / "a" / "run.json").to_dict() == run["config"]
    # the same run from its run.json, and from the same settings written as YAML
    (tmp_path / "run.yaml").write_text(yaml.safe_dump(run["config"]))
    for i, cfg in enumerate([tmp_path / "a" / "run.json", tmp_path / "run.yaml"]):
        code, _, err = _run(["-q", "track", str(video), "--config", str(cfg), "-o", str(tmp_path / f"b{i}")],
                            capsys)
        assert code == 0, err
        assert (tmp_path / f"b{i}" / "targets.csv").read_text() == (tmp_path / "a" / "targets.csv").read_text()
        assert json.loads((tmp_path / f"b{i}" / "run.json").read_text())["config"] == run["config"]
