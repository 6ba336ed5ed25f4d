"""DistributedDataParallel with two CPU processes (gloo), started the way torchrun starts them."""

from __future__ import annotations

import os

import torch
import torch.multiprocessing as mp
from test_ndpe_synth import write_synthetic_scene

from usv_docking.loopback import free_port


def _rank_main(rank: int, world: int, port: int, data: str, out: str, cache: str, result_dir: str) -> None:
    # torchrun's environment contract; the library reads nothing else.
    os.environ.update(
        {
            "MASTER_ADDR": "127.0.0.1",
            "MASTER_PORT": str(port),
            "RANK": str(rank),
            "WORLD_SIZE": str(world),
            "LOCAL_RANK": str(rank),
        }
    )
    torch.set_num_threads(1)
    from usv_docking.ndpe.train import TrainConfig, train

    cfg = TrainConfig(
        data=[data],
        out=out,
        backbone="resnet_lite",
        arch_kwargs={"widths": [8, 8, 16, 16, 32], "hidden": 32, "pool": 2},
        epochs=1,
        lr=0.01,
        batch_size=8,
        image_size=32,
        cache_dir=cache,
        device="cpu",
        progress=False,
        mc_samples=0,
    )
    res = train(cfg)
    torch.save(
        {
            "state": res.model.state_dict(),
            "paths": res.paths,
            "history": res.history,
            "world": res.checkpoint["train_config"]["world_size"],
        },
        os.path.join(result_dir, "rank%d.pt" % rank),
    )


def test_two_cpu_processes_train_to_identical_weights(tmp_path):
    data = str(tmp_path / "data")
    write_synthetic_scene(os.path.join(data, "scene_000"), 20, height=40, width=40, seed=0)
    out, cache, res = str(tmp_path / "out"), str(tmp_path / "cache"), str(tmp_path / "res")
    os.makedirs(res)
    mp.spawn(_rank_main, args=(2, free_port(), data, out, cache, res), nprocs=2, join=True)
    r0 = torch.load(os.path.join(res, "rank0.pt"), weights_only=True)
    r1 = torch.load(os.path.join(res, "rank1.pt"), weights_only=True)
    assert r0["world"] == 2 and r1["world"] == 2
    assert r0["state"].keys() == r1["state"].keys()
    for k in r0["state"]:
        assert torch.equal(r0["state"][k], r1["state"][k]), k
    # ... because the steps synchronised them, not because nothing happened
    from usv_docking.ndpe.model import build_model

    torch.manual_seed(0)  # fit() seeds with the config's seed (0) before building the model
    init = build_model("resnet_lite", widths=[8, 8, 16, 16, 32], hidden=32, pool=2).state_dict()
    assert not torch.equal(init["classifier.0.weight"], r0["state"]["classifier.0.weight"])
    # the loss both ranks report is the all-reduced one
    assert r0["history"][0]["train_loss"] == r1["history"][0]["train_loss"] > 0
    # only rank 0 wrote files
    assert r0["paths"] and not r1["paths"]
    assert sorted(os.listdir(out)) == ["best.pt", "last.pt", "loss.png", "losses.csv", "train_summary.json"]
