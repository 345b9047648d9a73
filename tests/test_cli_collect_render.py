"""``mtfactors collect`` and ``mtfactors render``: outputs and one-line errors."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from mtfactors import Transitions
from mtfactors.cli import main
from mtfactors.envs.render import LEGEND_HEIGHT


def run_cli(capsys, *argv):
    try:
        code = main(list(argv))
    except SystemExit as exit_:  # argparse errors
        code = exit_.code
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_collect_writes_loadable_data(tmp_path, capsys):
    out = tmp_path / "data.npz"
    code, stdout, stderr = run_cli(capsys, "collect", "--samples", "30", "--seed", "4", "--out", str(out))
    assert code == 0 and stderr == ""
    summary = json.loads(stdout)
    assert summary["samples"] == 30 and summary["seed"] == 4
    data = Transitions.load(out)
    assert data.states.shape == (30, 41, 5)
    code, _, _ = run_cli(capsys, "collect", "--samples", "30", "--seed", "4", "--out", str(tmp_path / "again.npz"))
    np.testing.assert_array_equal(Transitions.load(tmp_path / "again.npz").next_states, data.next_states)


def test_render_writes_an_animated_gif(tmp_path, capsys):
    out = tmp_path / "episode.gif"
    code, stdout, stderr = run_cli(capsys, "render", "--seed", "0", "--out", str(out), "--pixels", "96")
    assert code == 0 and stderr == ""
    summary = json.loads(stdout)
    assert summary["outcome"] in {"goal", "shore", "truncated"}
    with Image.open(out) as gif:
        assert gif.size == (96, 96 + LEGEND_HEIGHT)  # (width, height): the lake and the colour key below it
        assert gif.n_frames == summary["steps"] + 1
        first = np.asarray(gif.convert("RGB"))
        gif.seek(gif.n_frames - 1)
        assert not np.array_equal(first, np.asarray(gif.convert("RGB")))
    code, again, _ = run_cli(capsys, "render", "--seed", "0", "--out", str(tmp_path / "b.gif"), "--pixels", "96")
    assert json.loads(again)["steps"] == summary["steps"]
    assert (tmp_path / "b.gif").read_bytes() == out.read_bytes()


@pytest.mark.parametrize(
    "argv, match",
    [
        (["collect", "--samples", "0", "--out", "{tmp}/a.npz"], "--samples must be >= 1"),
        (["collect", "--samples", "ten", "--out", "{tmp}/a.npz"], "invalid int value"),
        (["collect", "--samples", "5", "--seed", "-2", "--out", "{tmp}/a.npz"], "non-negative"),
        (["collect", "--samples", "5", "--out", "{tmp}/a.txt"], "must end with .npz"),
        (["collect", "--samples", "5", "--out", "/proc/a.npz"], ""),
        (["collect", "--samples", "5"], "required: --out"),
        (["render", "--seed", "-1", "--out", "{tmp}/a.gif"], "--seed must be a non-negative int"),
        (["render", "--seed", "x", "--out", "{tmp}/a.gif"], "invalid int value"),
        (["render", "--out", "{tmp}/a.png"], "--out must end with .gif"),
        (["render", "--out", "{tmp}/a.gif", "--fps", "0"], "--fps must be in"),
        (["render", "--out", "{tmp}/a.gif", "--pixels", "5"], "--pixels must be in"),
        (["render", "--out", "/proc/a.gif", "--pixels", "64"], "cannot write /proc/a.gif"),
        (["render"], "required: --out"),
        (["paint"], "invalid choice"),
    ],
)
def test_bad_arguments_give_one_line_and_exit_2(tmp_path, capsys, argv, match):
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    code, stdout, stderr = run_cli(capsys, *argv)
    assert code == 2
    assert stderr.count("\n") == 1 and "Traceback" not in stderr
    assert match in stderr
    assert not any(name.endswith(".tmp") for name in os.listdir(tmp_path))


def test_console_script_error_has_no_traceback(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "mtfactors.cli", "render", "--seed", "-5", "--out", str(tmp_path / "a.gif")],
        capture_output=True, text=True, timeout=120,
    )
    assert result.returncode == 2
    assert result.stderr.strip() == "mtfactors render: error: --seed must be a non-negative int, got -5"


# ---------------------------------------------------------- the renderer
def test_frames_show_types_goal_and_links():
    from mtfactors.envs import render
    from mtfactors.envs.lake import LakeCrossing

    lake = LakeCrossing()
    state = np.zeros((41, 5))
    grid = np.stack(np.meshgrid(np.arange(7), np.arange(7)), -1).reshape(-1, 2)[:41]
    state[:, :2] = 20.0 + 20.0 * grid  # 20 apart: no interactions
    frame = render.render_frame(lake, state, pixels=220, margin=10.0)
    colours = {tuple(c) for c in frame.reshape(-1, 3)}
    for t in range(5):
        assert tuple(render.TYPE_COLOURS[t]) in colours
    assert tuple(render._GOAL) in colours and tuple(render._LINK) not in colours
    state[1:, 0] = 100 + np.arange(40) * 0.01  # everything piled up: interactions
    state[1:, 1] = 100 + np.arange(40) * 2.0
    assert tuple(render._LINK) in {tuple(c) for c in render.render_frame(lake, state).reshape(-1, 3)}
    with pytest.raises(ValueError, match="state must have shape"):
        render.render_frame(lake, state[:40])
    with pytest.raises(ValueError, match="state must be finite"):
        render.render_frame(lake, state * np.nan)
    with pytest.raises(ValueError, match="state must have shape"):
        render.render_frame(lake, state[None])


def test_save_gif_rejects_bad_frames(tmp_path):
    from mtfactors.envs.render import save_gif

    with pytest.raises(ValueError, match="at least one frame"):
        save_gif([], tmp_path / "a.gif")
    with pytest.raises(ValueError, match="frame 1 has dtype"):
        save_gif([np.zeros((8, 8, 3), np.uint8), np.zeros((9, 8, 3), np.uint8)], tmp_path / "a.gif")
    with pytest.raises(ValueError, match="frame 0 has dtype float64"):
        save_gif([np.zeros((8, 8, 3))], tmp_path / "a.gif")
    with pytest.raises(ValueError, match="must end with .gif"):
        save_gif([np.zeros((8, 8, 3), np.uint8)], tmp_path / "a.png")
    with pytest.raises(ValueError, match="fps must be"):
        save_gif([np.zeros((8, 8, 3), np.uint8)], tmp_path / "a.gif", fps=-1)
    noisy = np.random.default_rng(0).integers(0, 256, (2, 16, 16, 3), dtype=np.uint8)  # any colours: quantised
    save_gif(list(noisy), tmp_path / "noisy.gif")
    with Image.open(tmp_path / "noisy.gif") as gif:
        assert gif.n_frames == 2
    assert sorted(os.listdir(tmp_path)) == ["noisy.gif"]


def test_the_legend_strip_keys_every_type_and_keeps_the_gif_palette():
    from mtfactors.envs import LakeCrossing
    from mtfactors.envs.render import TYPE_COLOURS, _to_palette, render_frame

    lake = LakeCrossing()
    state = lake.sample_initial(0)
    plain = render_frame(lake, state, pixels=200)
    keyed = render_frame(lake, state, pixels=200, legend=True)
    assert keyed.shape == (200 + LEGEND_HEIGHT, 200, 3)
    np.testing.assert_array_equal(keyed[:200], plain)  # the lake itself is unchanged
    strip = keyed[200:].reshape(-1, 3)
    for colour in TYPE_COLOURS:  # a swatch of the boat and of each of the 4 types
        assert np.any(np.all(strip == colour, axis=1))
    assert _to_palette([keyed])[0].mode == "P"  # only the module's colours: the fixed palette still serves


def test_a_lake_of_many_objects_from_the_command_line(tmp_path, capsys):
    # collect at the paper's density with 30 objects per type; fit reads the lake from the file; evaluate needs
    # the same lake; the option is refused for another domain and below one object
    from mtfactors.envs.lake import LakeParams

    data_path, model_path = tmp_path / "big.npz", tmp_path / "st.npz"
    code, _, stderr = run_cli(capsys, "collect", "--samples", "40", "--objects-per-type", "30", "--out", str(data_path))
    assert code == 0 and stderr == ""
    data = Transitions.load(data_path)
    assert data.states.shape == (40, 121, 5)
    assert data.domain["params"]["size"] == LakeParams.with_density((30,) * 4).size == pytest.approx(200 * 3 ** 0.5)
    code, _, _ = run_cli(capsys, "fit", str(data_path), "--method", "st", "--out", str(model_path))
    assert code == 0
    code, stdout, _ = run_cli(capsys, "evaluate", "--policy", "st", "--model", str(model_path), "--objects-per-type",
                              "30", "--episodes", "2", "--fqi-samples", "500", "--max-steps", "3")
    assert code == 0 and "over 2 episodes" in stdout
    code, _, stderr = run_cli(capsys, "evaluate", "--policy", "st", "--model", str(model_path), "--episodes", "2",
                              "--fqi-samples", "500", "--max-steps", "3")
    assert code == 2 and stderr.count("\n") == 1
    for extra in (["--objects-per-type", "0"], ["--objects-per-type", "3", "--domain", "beads"]):
        code, _, stderr = run_cli(capsys, "collect", "--samples", "5", "--out", str(tmp_path / "x.npz"), *extra)
        assert code == 2 and "--objects-per-type" in stderr and stderr.count("\n") == 1
