"""Where the per-stream motion pipeline spends its time, in process (``runtime.bench.simulate``), one thread.

    python scripts/profile_pipeline.py [--weights DIR]            # timings, best of 3, and the cProfile shares
    PYTHONPATH=/path/to/other/install python -P scripts/profile_pipeline.py   # another tree, for a side by side

Prints, as JSON: the wall time of stream mode (hop 4, lookahead 2, 4 streams x 10 s) and chunk mode (16 streams
x 30 s), best of three, and the shares of finishing (``windows.finish_blocks``), feature extraction
(``features.extract_features`` and the per-frame ``features.uniform_bones``) and the forward pass
(``Stylizer.stylize_windows``) in a cProfile of the stream
run (the docs/runtime.md table "Where stream-mode time goes").
"""

from __future__ import annotations

import argparse
import cProfile
import json
import pstats


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--weights", default=None, help="a checkpoint folder or shipped variant (default: the shipped)")
    args = ap.parse_args(argv)
    import torch

    from morphostyle.model.infer.stylizer import Stylizer
    from morphostyle.runtime.bench import simulate

    torch.set_num_threads(1)
    st = Stylizer.load(args.weights) if args.weights else Stylizer.load()
    simulate(st, 1, 4.0, "stream", True, True, 4, 2)  # warm-up
    out: dict = {}
    for name, run in (("stream hop 4 lookahead 2, 4 x 10 s", (4, 10.0, "stream", True, True, 4, 2)),
                      ("chunk, 16 x 30 s", (16, 30.0, "chunk", True, True, 0, 0))):
        out[name] = round(min(simulate(st, *run)[0] for _ in range(3)), 3)
    prof = cProfile.Profile()
    prof.enable()
    simulate(st, 4, 10.0, "stream", True, True, 4, 2)
    prof.disable()
    stats = pstats.Stats(prof).stats  # type: ignore[attr-defined]

    def cum(fn: str) -> float:
        return sum(v[3] for k, v in stats.items() if k[2] == fn)

    total = cum("simulate")
    out["profiled stream run, s"] = round(total, 2)
    for part, fns in (("finishing", ("finish_blocks",)), ("features", ("extract_features", "uniform_bones")),
                      ("forward", ("stylize_windows",))):
        out[f"share: {part}"] = f"{100 * sum(cum(fn) for fn in fns) / total:.0f} %"
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
