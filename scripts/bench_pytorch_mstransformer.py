#!/usr/bin/env python3
"""PyTorch's MS-Transformer cost on this CPU (2 threads), beside `cargo bench --workspace
--bench mstransformer`: inference of one 224×224 image through the authors' MSTransPoseNet,
and a training step (forward, backward, Adam) of its transformers and heads on fixed backbone
maps, batch 8, for 224 and 128 pixel inputs. Median of 10 runs after 2 warm-up runs.

    /tmp/ptenv/bin/python scripts/bench_pytorch_mstransformer.py --repo /tmp/mst

(`--repo`: a checkout of yolish/multi-scene-pose-transformer, as for
`scripts/mstransformer_reference.py`, whose set-up this reuses.)
"""
import argparse
import os
import statistics
import sys
import time

import torch

sys.path.insert(0, os.path.dirname(__file__))
from mstransformer_reference import authors_model, import_authors  # noqa: E402

SCENES = 4
BATCH = 8


def median_time(f) -> float:
    times = []
    for i in range(12):
        t0 = time.perf_counter()
        f()
        if i >= 2:
            times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repo", required=True)
    args = ap.parse_args()
    torch.set_num_threads(2)
    ms_cls, _ = import_authors(os.path.abspath(args.repo))
    model = authors_model(ms_cls)

    model.eval()
    x = torch.randn(1, 3, 224, 224)
    with torch.no_grad():
        t = median_time(lambda: model({"img": x, "scene": None}))
    print(f"inference 224 batch 1: {t * 1e3:.1f} ms")

    model.train()
    params = [p for n, p in model.named_parameters() if not n.startswith("backbone.0")]
    optim = torch.optim.Adam(params, lr=1e-4, weight_decay=1e-4)
    pos_embed = model.backbone[1]
    scenes = torch.tensor([i % SCENES for i in range(BATCH)])
    nll = torch.nn.NLLLoss()
    for size in [224, 128]:
        r3 = torch.randn(BATCH, 40, size // 8, size // 8)
        r4 = torch.randn(BATCH, 112, size // 16, size // 16)
        mask3 = torch.zeros(BATCH, size // 8, size // 8, dtype=torch.bool)
        mask4 = torch.zeros(BATCH, size // 16, size // 16, dtype=torch.bool)

        class Maps:
            def __init__(self, t):
                self.tensors = t

        def step():
            optim.zero_grad()
            p3, p4 = pos_embed(Maps(r3)), pos_embed(Maps(r4))
            t = model.transformer_t(model.input_proj_t(r4), mask4, model.query_embed_t.weight, p4)[0][0]
            rot = model.transformer_rot(model.input_proj_rot(r3), mask3, model.query_embed_rot.weight, p3)[0][0]
            log_p = model.log_softmax(model.scene_embed(torch.cat((t, rot), dim=2))).squeeze(2)
            w = torch.zeros_like(t)
            w[range(BATCH), scenes, :] = 1
            res = model.forward_heads({
                "global_desc_t": (w * t).sum(dim=1),
                "global_desc_rot": (w * rot).sum(dim=1),
                "scene_log_distr": log_p,
                "max_indices": scenes,
            })
            pose = res["pose"]
            lx = (pose[:, :3]).abs().mean()
            lq = (torch.nn.functional.normalize(pose[:, 3:], dim=1) - torch.tensor([1.0, 0, 0, 0])).abs().mean()
            loss = lx + lq * torch.exp(torch.tensor(3.0)) - 3.0 + nll(log_p, scenes)
            loss.backward()
            optim.step()

        t = median_time(step)
        print(f"train step {size} batch {BATCH} (cached maps): {t * 1e3:.0f} ms ({BATCH / t:.1f} images/s)")


if __name__ == "__main__":
    main()
