"""`samcli eval efficiency` (Table 6): parameter count and median runtime on random inputs."""
import json

import torch
from typer.testing import CliRunner

from eval_fixtures import tiny_weights
from sam import SAM
from sam.eval.efficiency import measure_efficiency, random_inputs
from samcli.main import app


def test_random_inputs_shapes():
    data = random_inputs(17, 128, batch=2, size=(320, 240))
    k = data["image0"]["keypoints"]
    assert k.shape == (2, 17, 2) and data["image1"]["descriptors"].shape == (2, 17, 128)
    assert (k[..., 0] <= 320).all() and (k[..., 1] <= 240).all()
    assert torch.allclose(data["image0"]["descriptors"].norm(dim=-1), torch.ones(2, 17))


def test_measure_efficiency_runs_each_size_as_asked_and_reports_the_paper_size():
    """Each keypoint count is run warmup + repeats times on inputs of that size, and the rows report the timed
    ones; the paper configuration reports the paper's parameter count (Table 6: 14.8M) within 2 %."""
    model = SAM(input_dim=128, descriptor_dim=32, n_layers=1, num_heads=2, sinkhorn_iterations=5)
    sizes = []
    model.register_forward_pre_hook(lambda m, args: sizes.append(args[0]["image0"]["keypoints"].shape[1]))
    r = measure_efficiency(model, (8, 32), repeats=3, warmup=1)
    assert sizes == [8] * 4 + [32] * 4
    assert [row["keypoints"] for row in r["rows"]] == [8, 32]
    for row in r["rows"]:
        assert row["repeats"] == 3 and 0 < row["min_ms"] <= row["median_ms"] <= row["max_ms"]
    paper = measure_efficiency(SAM(), (8,), repeats=1, warmup=0)
    assert abs(paper["params_m"] - 14.8) / 14.8 < 0.02 and paper["config"]["n_layers"] == 9


def test_cli_efficiency(tmp_path):
    w = tiny_weights(tmp_path / "tiny.safetensors")
    out = tmp_path / "eff.json"
    r = CliRunner().invoke(app, ["eval", "efficiency", "--weights", str(w), "--keypoints", "16", "48",
                                 "--repeats", "2", "--warmup", "0", "--out", str(out)])
    assert r.exit_code == 0, r.output
    rep = json.loads(out.read_text())
    assert [row["keypoints"] for row in rep["rows"]] == [16, 48]
    assert rep["config"]["descriptor_dim"] == 32 and rep["model"] == str(w)
    assert "SAM @48 keypoints" in r.stdout
    r = CliRunner().invoke(app, ["eval", "efficiency", "--weights", str(tmp_path / "none.safetensors")])
    assert r.exit_code == 1 and "weights not found" in r.stderr
