"""Videos of evaluated episodes (haco_jax/evaluation/video.py, ``haco eval --video``)."""

import json
import os

import numpy as np
import pytest

from haco_jax.evaluation import video
from haco_jax.evaluation.rollout import evaluate
from haco_jax.evaluation.video import VideoRecorder, VideoSettings
from tests.tiny_env import TinyDriveEnv


def _frames(path):
    import imageio.v3 as iio

    return np.asarray(iio.imread(path, index=None))


def _constant_policy(obs):
    return np.array([0.3, 0.0], np.float32)


@pytest.mark.parametrize("every, expected", [(1, 6), (2, 4), (5, 2)])
def test_one_gif_per_episode_with_the_expected_frames(tmp_path, every, expected):
    """An episode of T=5 steps: the reset frame, every `every`-th step and the last step."""
    env = VideoRecorder(TinyDriveEnv(5, render_mode="rgb_array"), VideoSettings(str(tmp_path), every=every, width=120,
                                                                                  fmt="gif"))  # fmt: skip
    result = evaluate(_constant_policy, env, 2)
    assert result["episodes"] == 2
    assert [os.path.basename(p) for p in env.paths] == ["episode000_scene0.gif", "episode001_scene1.gif"]
    assert env.frame_counts == [expected, expected]
    frames = _frames(env.paths[0])
    # the tiny env renders (60, 80): scaled to 120 wide -> 90 high, plus the HUD panel
    assert frames.shape[:3] == (expected, 90 + video.HUD_HEIGHT, 120)
    assert frames.shape[3] in (3, 4)
    # the view is in the top part (the env's white bar), the HUD panel (dark) below it
    assert frames[-1, 45, 10, :3].mean() > 150 and frames[-1, 45, 100, :3].mean() < 30
    assert np.abs(frames[-1, -2:, :, :3].astype(int) - (25, 25, 30)).max() < 12  # the HUD panel colour


def test_only_the_first_episodes_are_recorded(tmp_path):
    env = VideoRecorder(TinyDriveEnv(3, render_mode="rgb_array"), VideoSettings(str(tmp_path), fmt="gif", episodes=1))
    evaluate(_constant_policy, env, 3)
    assert len(env.paths) == 1 and os.listdir(tmp_path) == ["episode000_scene0.gif"]


def test_settings_and_env_are_checked(tmp_path):
    with pytest.raises(ValueError, match="every"):
        VideoSettings(str(tmp_path), every=0)
    with pytest.raises(ValueError, match="format"):
        VideoSettings(str(tmp_path), fmt="avi")
    with pytest.raises(ValueError, match="rgb_array"):
        VideoRecorder(TinyDriveEnv(3), VideoSettings(str(tmp_path), fmt="gif"))


def test_auto_format_falls_back_to_gif_without_ffmpeg(monkeypatch):
    monkeypatch.setattr(video, "ffmpeg_available", lambda: False)
    assert video.resolve_format("auto") == "gif"
    with pytest.raises(ValueError, match="imageio-ffmpeg"):
        video.resolve_format("mp4")


@pytest.mark.skipif(not video.ffmpeg_available(), reason="imageio-ffmpeg is not installed")
def test_mp4_when_ffmpeg_is_installed(tmp_path):
    assert video.resolve_format("auto") == "mp4"
    env = VideoRecorder(TinyDriveEnv(8, render_mode="rgb_array"), VideoSettings(str(tmp_path), width=64, fps=5))
    evaluate(_constant_policy, env, 1)
    assert env.paths[0].endswith(".mp4") and env.frame_counts == [9]
    frames = _frames(env.paths[0])
    assert frames.shape[0] == 9 and frames.shape[1:3] == (48 + video.HUD_HEIGHT, 64)


def test_cli_eval_writes_a_video_per_episode(tmp_path, capsys):
    """``haco eval --policy P --video DIR`` on SafeDriving: one GIF per episode, listed in the JSON."""
    from haco_jax.cli import main
    from haco_jax.config import HACOConfig
    from haco_jax.envs import EnvConfig
    from haco_jax.envs.observation import observation_dim
    from haco_jax.learners.haco import create
    from haco_jax.runs.policy_file import save_policy

    state = create(HACOConfig(hidden_sizes=(16, 16), matmul_dtype="float32"), observation_dim(8), 2, seed=0)
    path = save_policy(str(tmp_path / "policy.msgpack"), state, "haco", EnvConfig(lidar_beams=8, horizon=12))
    out, vids = tmp_path / "m.json", tmp_path / "videos"
    args = ["eval", "--policy", path, "--scene-seeds", "100009,100025", "--out", str(out), "--video", str(vids)]
    assert main([*args, "--video-format", "gif", "--video-every", "4", "--video-width", "160"]) == 0
    result = json.loads(out.read_text())
    names = sorted(os.listdir(vids))
    assert names == [f"{tmp_path.name}_episode000_scene100009.gif", f"{tmp_path.name}_episode001_scene100025.gif"]
    assert [os.path.basename(p) for p in result["videos"]] == names
    for detail, name in zip(result["episodes_detail"], names):
        frames = _frames(os.path.join(vids, name))
        steps = detail["length"]
        assert frames.shape[0] == 1 + steps // 4 + (steps % 4 != 0)
        assert frames.shape[2] == 160
    assert "wrote" in capsys.readouterr().out
    assert main([*args, "--video-every", "0"]) == 2  # a bad setting is one error line
