#!/usr/bin/env python3
"""PyTorch's extraction throughput for the comparison in the README (same machine, 2 threads).

Times the pooled-feature pass (what `hrapr extract` and the frozen-backbone training run) of
EfficientNet-B0 and -Lite0 at 224x224, batch 1 and 16, like `cargo bench -p hrapr-learn --bench
extraction`. Median of 10 runs after 2 warm-up runs.

    /tmp/ptenv/bin/python scripts/bench_pytorch_extraction.py
"""
import statistics
import time

import torch
from efficientnet_lite_pytorch import EfficientNet


def main() -> None:
    torch.set_num_threads(2)
    for name in ["efficientnet-b0", "efficientnet-lite0"]:
        model = EfficientNet.from_name(name).eval()
        for batch in [1, 16]:
            x = torch.randn(batch, 3, 224, 224)
            times = []
            with torch.no_grad():
                for i in range(12):
                    t0 = time.perf_counter()
                    model.extract_features(x).mean(dim=(2, 3))
                    if i >= 2:
                        times.append(time.perf_counter() - t0)
            med = statistics.median(times)
            print(f"{name} batch {batch:2d}: {med * 1e3:8.1f} ms/batch, {batch / med:6.1f} images/s")


if __name__ == "__main__":
    main()
