"""RSS of a process running the shipped model over random batch sizes (what a worker does), to see
what oneDNN's primitive cache holds (runtime/native.py; docs/runtime.md, "Soak").

    python scripts/rss_batch_shapes.py                  # the default (or $ONEDNN_PRIMITIVE_CACHE_CAPACITY)
    python scripts/rss_batch_shapes.py --capacity 128   # the runtime's bound, set before the first forward
    python scripts/rss_batch_shapes.py --capacity 0     # no cache
    python scripts/rss_batch_shapes.py --no-buckets     # every batch size its own shape (before the padding)

Prints the RSS (MiB) every ``--every`` forwards and the wall time.
"""

from __future__ import annotations

import argparse
import os
import time


def rss_mib() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--capacity", type=int, default=None, help="ONEDNN_PRIMITIVE_CACHE_CAPACITY for this process")
    ap.add_argument("--forwards", type=int, default=1200)
    ap.add_argument("--every", type=int, default=200)
    ap.add_argument("--max-batch", type=int, default=48)
    ap.add_argument("--no-buckets", action="store_true", help="run every batch size unpadded (batch_buckets off)")
    args = ap.parse_args()
    if args.capacity is not None:
        os.environ["ONEDNN_PRIMITIVE_CACHE_CAPACITY"] = str(args.capacity)
    import numpy as np
    import torch

    from morphostyle.model.infer.stylizer import Stylizer, StylizerConfig

    torch.set_num_threads(1)
    st = Stylizer.load(config=StylizerConfig(batch_buckets=not args.no_buckets))
    rng = np.random.default_rng(0)
    x = rng.standard_normal((args.max_batch, 196, 263)).astype(np.float32) * 0.1 + st.model.backbone.feat_mean.numpy()
    style = st.presets[next(iter(st.presets))]
    beta = np.zeros(6, np.float32)
    t0, marks = time.time(), []
    for i in range(args.forwards):
        b = int(rng.integers(1, args.max_batch + 1))
        st.stylize_windows(list(x[:b]), [style] * b, [beta] * b, [1.0] * b)
        if i % args.every == 0:
            marks.append(round(rss_mib()))
    marks.append(round(rss_mib()))
    print(f"capacity {os.environ.get('ONEDNN_PRIMITIVE_CACHE_CAPACITY', 'default')}: RSS MiB {marks}, "
          f"{time.time() - t0:.0f} s")


if __name__ == "__main__":
    main()
