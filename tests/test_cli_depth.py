"""``python -m thesislib depth``: the CLI contract (README "Library layout") on a tiny config:
train writes a checkpoint, eval rebuilds the model from it alone, bad input is named."""
import json

import pytest

from thesislib import cli
from thesislib.checkpoint import latest_checkpoint
from thesislib.data.paths import sample_path
from thesislib.tasks import depth as task
from thesislib.tasks import depth_cli, depth_study

TINY = """\
model: densedepth-n
size: [64, 96]
data: {n_train: 4, n_test: 2}
train: {max_steps: 2, batch_size: 2, lr: 0.002, log_every: 1, progress: false}
"""


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A two-step run of the tiny config: its checkpoint folder and config file."""
    folder = tmp_path_factory.mktemp("depth_cli")
    (folder / "tiny.yaml").write_text(TINY)
    assert cli.main(["depth", "train", "--config", str(folder / "tiny.yaml"), "--out", str(folder / "run")]) == 0
    return folder


def test_train_writes_a_checkpoint_and_eval_needs_no_model_flags(trained, capsys):
    checkpoint, state, _ = latest_checkpoint(trained / "run")
    assert state["model_name"] == "densedepth-n" and state["step"] == 2
    capsys.readouterr()
    assert cli.main(["depth", "eval", "--checkpoint", str(checkpoint), "size=[64,96]", "crop=null",
                     "data.n_train=4", "data.n_test=2"]) == 0
    scores = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert scores["images"] == 2 and 0 < scores["abs_rel"] < 10
    kitti = sample_path("kitti_depth", "metric3d_kitti_demo")  # real frames in the rgb/ + depth/ layout
    assert cli.main(["depth", "eval", "--checkpoint", str(checkpoint), "--data", str(kitti), "size=[64,224]"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["images"] >= 1


def test_help_lists_the_fields_with_defaults(capsys):
    with pytest.raises(SystemExit):
        cli.main(["depth", "train", "--help"])
    text = capsys.readouterr().out
    assert "model (str) = 'swin-depth-t'" in text and "train.lr (float) = 0.0001" in text
    assert "train.max_steps (int) = 105000" in text  # 30 epochs of 3,500 frames (§4.1.2, §4.2.2)
    with pytest.raises(SystemExit):
        cli.main(["depth", "study", "--help"])
    assert "warmup_fraction (float) = 0.05" in capsys.readouterr().out


@pytest.mark.parametrize("argv,named", [
    (["train", "epochs=3"], "epochs"),                          # unknown key
    (["train", "train.max_steps=many"], "train.max_steps"),     # wrong type
    (["train", "model=yolov5s"], "yolov5s"),                    # another chapter's model
    (["train", "model=swin-depth-n+skips"], "swin-depth-n+skips"),  # variants are names, not parsed
    (["study", "models=[unet]"], "unet"),
    (["eval", "--checkpoint", "missing.pt"], "missing.pt"),
])
def test_bad_input_is_one_named_error(argv, named, capsys):
    with pytest.raises(SystemExit) as exit_:
        cli.main(["depth", *argv])
    assert exit_.value.code == 2 and named in capsys.readouterr().err


def test_another_chapters_checkpoint_is_refused(tmp_path, capsys):
    from thesislib import models
    from thesislib.checkpoint import save_checkpoint

    path = tmp_path / "ckpt-unet.pt"
    save_checkpoint(path, models.create("unet"), step=0, model_name="unet")
    with pytest.raises(SystemExit) as exit_:
        cli.main(["depth", "eval", "--checkpoint", str(path)])
    assert exit_.value.code == 2 and str(path) in capsys.readouterr().err


def test_the_verbs_are_the_contract():
    assert [v.name for v in depth_cli.VERBS] == ["train", "eval", "study"]
    assert depth_cli.VERBS[0].config is task.DepthTrainConfig and depth_cli.VERBS[2].config is depth_study.DepthStudy
