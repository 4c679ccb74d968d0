"""Set the inference default strength stored in a style checkpoint (``mpsm.alpha_default``), keeping its tensors.

    python scripts/set_alpha_default.py model/weights/style.safetensors 0.75 --rule "the smallest alpha whose ..."

The Stylizer uses a checkpoint's ``mpsm.alpha_default`` when no alpha is given, so the default a user gets
travels with the weights it was chosen for. The checkpoint's other metadata (code revision, data fingerprint,
metrics, creation time) is kept; ``extra`` records the rule and the previous value.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from safetensors import safe_open
from safetensors.torch import load_file, save_file


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoint", type=Path)
    ap.add_argument("alpha", type=float)
    ap.add_argument("--rule", required=True, help="how the value was chosen (stored in the checkpoint)")
    args = ap.parse_args(argv)
    from morphostyle.model.config import ModelConfig

    with safe_open(str(args.checkpoint), framework="pt") as f:
        meta = dict(f.metadata() or {})
    if meta.get("kind") != "style":
        raise SystemExit(f"{args.checkpoint} is not a style checkpoint")
    cfg = json.loads(meta["config"])
    old = cfg["mpsm"].get("alpha_default")
    cfg["mpsm"]["alpha_default"] = float(args.alpha)
    ModelConfig.from_dict(cfg)  # still a valid configuration
    extra = json.loads(meta.get("extra") or "{}")
    extra["alpha_default"] = {"value": float(args.alpha), "previous": old, "rule": args.rule}
    meta["config"] = json.dumps(cfg, sort_keys=True)
    meta["extra"] = json.dumps(extra, sort_keys=True)
    tmp = args.checkpoint.with_name(args.checkpoint.name + ".tmp")
    save_file(load_file(str(args.checkpoint)), str(tmp), metadata=meta)
    tmp.replace(args.checkpoint)
    print(f"{args.checkpoint}: mpsm.alpha_default {old} -> {args.alpha}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
