"""Feet, floor, root and rest-pose measures of the shipped model's output on real clips, offline and streamed.

    python scripts/feet_report.py [--cache DIR] [--clips 3] [--out docs/feet.json] [--quick] [--weights DIR]
        [--split test|val|train] [--contacts input|output] [--lock K=V ...] [--track K=V ...] [--smooth K=V ...]

Clips: the Bandai test split's (``--split``) walks and runs (every walk/run content), the CMU clips (another rig,
other performers), and for stillness the Bandai takes of the split that move least (mean joint speed below ``STILL``
m/s; the 12 slowest), each styled with the next preset in turn. Bodies neutral, child, tall; every style preset at the
default alpha. Each preset x body gets ``--clips`` walk/run clips (rotating through the list, so every clip is used)
and one CMU clip. Every output is made twice: offline (``Stylizer.stylize``) and streamed in stream mode through the
worker's own per-stream pipeline in-process (``runtime.pipeline.StreamPipeline``, hop 10, lookahead 10, 3-frame
windows of positions).

Measures (``motion.footlock.toe_skate`` and the rest below):
* skate ratio: median horizontal toe speed near the toe's lowest height, output / input;
* floor: the lowest joint and End Site (toes, head, wrists; 5 cm, continuing their bone) over all
  frames (negative = below the floor), and the median height of the lowest foot joint over the
  frames where the input has a foot contact;
* root (offline and stream, root tracking "source"): mean and final horizontal distance between the
  output root and the performer's root (in the output's world);
* bones: the largest |bone length - target body's| over all frames;
* stillness: mean joint acceleration of the output / the input's on the still takes;
* rest pose: in a written BVH (T-pose, Mixamo names), the arms' rest directions against +-X and the
  neck's against +Y (degrees).
Prints a Markdown summary and writes every number to ``--out`` (JSON).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from morphostyle.errors import ConfigError
from morphostyle.model.config import override
from morphostyle.model.infer.stylizer import Stylizer
from morphostyle.model.infer.windows import CONTACT_SOURCES, FinishConfig, performer_frame, reference_root
from morphostyle.motion.features import extract_features
from morphostyle.motion.footlock import toe_skate
from morphostyle.motion.kinematics import forward_kinematics
from morphostyle.motion.skeleton import PARENTS
from morphostyle.paths import cache_dir

BODIES = ("neutral", "child", "tall")
LEAVES = (10, 11, 15, 20, 21)
END = 0.05  # metres: the BVH writer's End Site length


def stream_clip(st: Stylizer, pos: np.ndarray, style: str, body: str, alpha: float, hop: int = 10,
                look: int = 10, finish: FinishConfig | None = None,
                stream_window: int | None = None) -> dict[str, np.ndarray]:
    """A clip of canonical positions (T, 22, 3) at 20 fps through one in-process stream-mode pipeline."""
    from morphostyle.protocol.messages import Source, Style, Target, Window
    from morphostyle.runtime.banks import BodyBank, StyleBank
    from morphostyle.runtime.pipeline import Params, StreamPipeline
    from morphostyle.runtime.source import SourceConverter

    styles, bodies = StyleBank(st), BodyBank(st)
    ref = styles.resolve(Style(kind="preset", name=style))
    bid, b = bodies.resolve(Target(kind="preset", name=body))
    pipe = StreamPipeline("s", SourceConverter(Source(kind="canonical")), 20.0, Params(ref, bid, b, alpha),
                          mode="stream", hop=hop, lookahead=look, finish=finish or FinishConfig(root="source"),
                          **({"stream_window": stream_window} if stream_window else {}))
    blocks = []

    def run(jobs):
        for j in jobs:
            pipe.prepare(j)
            runs = j.runs()
            outs = st.stylize_windows([f for f, _ in runs], [p.style.code() for _, p in runs],
                                      [p.body.beta for _, p in runs], [p.alpha for _, p in runs],
                                      [j.width] * len(runs)) if runs else []
            blk = pipe.complete(j, outs)
            if blk is not None:
                blocks.append(blk)

    for i in range(0, len(pos), 3):
        w = Window(stream="s", first_frame=i, positions=pos[i : i + 3].astype(np.float32))
        pipe.check(w)
        run(pipe.feed(w, 0.0))
    run(pipe.flush(0.0))
    return {"positions": np.concatenate([x.positions for x in blocks]).astype(np.float64),
            "rotations": np.concatenate([x.rotations for x in blocks]).astype(np.float64),
            "root": np.concatenate([x.root for x in blocks]).astype(np.float64), "rest": b.skeleton}


def leaves_low(positions: np.ndarray, rotations: np.ndarray, offsets: np.ndarray) -> float:
    """Lowest End Site y over all frames: each leaf's End Site continues its bone's rest direction."""
    _, glob = forward_kinematics(rotations, positions[:, 0], offsets, PARENTS)  # (T, 22, 4)
    from morphostyle.motion.rotations import qrot

    low = np.inf
    for j in LEAVES:
        e = offsets[j] / max(np.linalg.norm(offsets[j]), 1e-12) * END
        tip = positions[:, j] + qrot(glob[:, j], np.broadcast_to(e, (len(positions), 3)))
        low = min(low, float(tip[:, 1].min()))
    return low


def measure(pos_in: np.ndarray, out: np.ndarray, rot: np.ndarray, offsets: np.ndarray, bones: np.ndarray,
            contact: np.ndarray, avatar) -> dict[str, float]:
    n = min(len(out), len(pos_in))
    ref = reference_root(pos_in[:n, 0], performer_frame(pos_in[0], avatar))  # the path scaled to the avatar's legs
    d = np.linalg.norm((out[:n, 0] - ref)[:, [0, 2]], axis=-1)
    feet = out[:n][:, [7, 8, 10, 11], 1].min(axis=1)
    c = contact[: n - 1].max(axis=1) > 0.5
    bl = np.linalg.norm(out[:, 1:] - out[:, list(PARENTS[1:])], axis=-1)
    return {"skate_in": toe_skate(pos_in, 20.0), "skate_out": toe_skate(out, 20.0),
            "lowest_joint": float(out[..., 1].min()), "lowest_end_site": leaves_low(out, rot, offsets),
            "contact_foot_height": float(np.median(feet[:-1][c])) if c.any() else float("nan"),
            "root_mean": float(d.mean()), "root_end": float(d[-1]), "bone_err": float(np.abs(bl - bones[1:]).max())}


STILL = 0.04  # m/s: a take whose joints move slower than this on average is a still take


def still_takes(cache, clips: list[dict]) -> list[dict]:
    """The clips whose mean joint speed is below ``STILL``, slowest first."""
    speed = []
    for c in clips:
        p = cache.load(c["clip_id"])["joints"]  # (T, 22, 3) at 20 fps
        speed.append(float(np.linalg.norm(np.diff(p, axis=0), axis=-1).mean()) * 20.0)
    return [clips[i] for i in np.argsort(speed) if speed[i] < STILL]


def accel(p: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(p, 2, axis=0), axis=-1).mean()) * 400.0  # m/s^2 at 20 fps


def rest_pose_check(st: Stylizer, pos: np.ndarray) -> dict[str, float]:
    from morphostyle.motion.bvh import read_bvh
    from morphostyle.motion.output import write_motion

    res = st.stylize(pos, "proud", "tall", None)
    with tempfile.TemporaryDirectory() as tmp:
        path, _, _ = write_motion(Path(tmp) / "o.bvh", res.rest, res.rotations, res.joints[:, 0], 20.0)
        bvh = read_bvh(path, units="m")
    names = list(bvh.names)

    def angle(child: str, axis) -> float:
        v = np.asarray(bvh.offsets[names.index(child)], np.float64)
        return float(np.degrees(np.arccos(np.clip(v @ axis / np.linalg.norm(v), -1, 1))))

    return {"left_arm_vs_+x": angle("mixamorig:LeftForeArm", np.array([1.0, 0, 0])),
            "right_arm_vs_-x": angle("mixamorig:RightForeArm", np.array([-1.0, 0, 0])),
            "neck_vs_+y": angle("mixamorig:Head", np.array([0.0, 1, 0]))}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cache", default=str(cache_dir("clips")))
    ap.add_argument("--clips", type=int, default=3, help="walk/run clips per preset x body")
    ap.add_argument("--out", default="docs/feet.json")
    ap.add_argument("--quick", action="store_true", help="two presets, one body (a smoke run)")
    ap.add_argument("--weights", default=None, help="a checkpoint folder or shipped variant (default: the shipped)")
    ap.add_argument("--split", default="test", choices=("train", "val", "test"),
                    help="the Bandai clips' split (default test; choose between models on val)")
    ap.add_argument("--contacts", default=None, choices=CONTACT_SOURCES,
                    help="which contacts the foot locker reads (default: the finishing default, FinishConfig)")
    ap.add_argument("--lock", nargs="*", default=[], metavar="KEY=VALUE",
                    help="foot-lock settings to try (motion.footlock.FootLockConfig fields, e.g. clearance=0.03)")
    ap.add_argument("--track", nargs="*", default=[], metavar="KEY=VALUE",
                    help="root-tracking settings to try (motion.footlock.RootTrackConfig fields, e.g. max_speed=3)")
    ap.add_argument("--pad", type=int, default=None, metavar="N",
                    help="still frames around each clip and stream (FinishConfig.still_pad; default the finishing's)")
    ap.add_argument("--smooth", nargs="*", default=[], metavar="KEY=VALUE",
                    help="stillness-filter settings to try (motion.smoothing.SmoothConfig fields, e.g. min_cutoff=0.3)")
    args = ap.parse_args(argv)
    import torch

    from morphostyle.motion.data.dataset import ClipCache

    torch.set_num_threads(1)
    cache = ClipCache(Path(args.cache))
    test = cache.split(args.split)
    gait = [c for c in test if c["dataset"].startswith("bandai") and c["content"].split("-")[0] in ("walk", "run")]
    cmu = [c for c in cache.clips if c["dataset"] == "cmu"]
    still = still_takes(cache, [c for c in test if c["dataset"].startswith("bandai")])
    st = Stylizer.load(args.weights) if args.weights else Stylizer.load()
    fin = FinishConfig(root="source")
    if args.contacts:
        fin = replace(fin, contacts=args.contacts)
        st.config = replace(st.config, finish=replace(st.config.finish, contacts=args.contacts))
    sets = [f"{key}.{kv}" for opt, key in ((args.lock, "lock"), (args.track, "track"), (args.smooth, "smooth"))
            for kv in opt]
    for item in sets:
        if item.partition("=")[0].split(".")[-1] in ("fps", "floor"):
            ap.error(f"{item!r}: the finishing sets fps and floor itself")
    try:  # config.override: unknown keys and ill-typed values are errors (values as JSON: true, 0.04, ...)
        fin = override(fin, sets, "--lock/--track/--smooth")
        st.config = replace(st.config, finish=override(st.config.finish, sets, "--lock/--track/--smooth"))
    except ConfigError as err:
        ap.error(str(err))
    if args.pad is not None:
        if args.pad < 0:
            ap.error(f"--pad {args.pad}: use 0 (none) or a number of frames")
        fin = replace(fin, still_pad=args.pad)
        st.config = replace(st.config, finish=replace(st.config.finish, still_pad=args.pad))
    presets = sorted(st.presets)[: 2 if args.quick else None]
    bodies = BODIES[:1] if args.quick else BODIES
    rows: list[dict] = []
    t0 = time.time()
    k = 0
    for body in bodies:
        bones = st.body(body).skeleton.bone_lengths
        for style in presets:
            picks = [("bandai", gait[(k + i) % len(gait)]) for i in range(args.clips)] + [("cmu", cmu[k % len(cmu)])]
            k += args.clips
            for kind, clip in picks:
                pos = cache.load(clip["clip_id"])["joints"].astype(np.float64)  # (T, 22, 3) at 20 fps
                contact = extract_features(pos)[:, -4:]
                off = st.stylize(pos, style, body, None)
                rows.append({"mode": "offline", "kind": kind, "clip": clip["clip_id"], "style": style, "body": body,
                             **measure(pos, off.joints, off.rotations, off.rest.offsets, bones, contact,
                                     st.body(body).skeleton)})
                s = stream_clip(st, pos, style, body, st.default_alpha, finish=fin)
                fk_rest = off.rest  # the same body; stream rotations are on its own fitted rest
                rows.append({"mode": "stream", "kind": kind, "clip": clip["clip_id"], "style": style, "body": body,
                             **measure(pos, s["positions"], s["rotations"], fk_rest.offsets, bones, contact,
                                     st.body(body).skeleton)})
        print(f"{body}: {len(rows)} outputs, {time.time() - t0:.0f} s", flush=True)
    stills = []
    for i, clip in enumerate(still[: 4 if args.quick else 12]):
        pos = cache.load(clip["clip_id"])["joints"].astype(np.float64)
        style = presets[i % len(presets)]
        for mode in ("offline", "stream"):
            out = (st.stylize(pos, style, "neutral", None).joints if mode == "offline"
                   else stream_clip(st, pos, style, "neutral", st.default_alpha, finish=fin)["positions"])
            stills.append({"mode": mode, "clip": clip["clip_id"], "style": style, "accel_in": accel(pos),
                           "accel_out": accel(out)})
    rest = rest_pose_check(st, cache.load(gait[0]["clip_id"])["joints"].astype(np.float64))
    summary = {}
    for mode in ("offline", "stream"):
        for kind in ("bandai", "cmu"):
            r = [x for x in rows if x["mode"] == mode and x["kind"] == kind]
            if not r:
                continue
            ratio = np.array([x["skate_out"] / max(x["skate_in"], 1e-3) for x in r])
            summary[f"{mode}/{kind}"] = {
                "outputs": len(r), "skate_ratio_median": float(np.median(ratio)), "skate_ratio_max": float(ratio.max()),
                "skate_ratio_share_over_1.5": float((ratio > 1.5).mean()),
                "skate_out_median_m_s": float(np.median([x["skate_out"] for x in r])),
                "skate_in_median_m_s": float(np.median([x["skate_in"] for x in r])),
                "lowest_joint_min_m": float(min(x["lowest_joint"] for x in r)),
                "lowest_end_site_min_m": float(min(x["lowest_end_site"] for x in r)),
                "contact_foot_height_median_m": float(np.nanmedian([x["contact_foot_height"] for x in r])),
                "root_mean_max_m": float(max(x["root_mean"] for x in r)),
                "root_mean_median_m": float(np.median([x["root_mean"] for x in r])),
                "root_end_max_m": float(max(x["root_end"] for x in r)),
                "bone_err_max_m": float(max(x["bone_err"] for x in r))}
        s = [x for x in stills if x["mode"] == mode]
        if s:
            ratios = [x["accel_out"] / x["accel_in"] for x in s]
            summary[f"{mode}/still"] = {"takes": len(s), "accel_ratio_median": float(np.median(ratios)),
                                        "accel_ratio_max": float(max(ratios))}
    summary["rest_pose_degrees"] = rest
    Path(args.out).write_text(json.dumps({"summary": summary, "rows": rows, "stills": stills}, indent=1))
    for key, v in summary.items():
        print(f"\n{key}")
        for kk, vv in v.items():
            print(f"  {kk}: {vv:.4g}" if isinstance(vv, float) else f"  {kk}: {vv}")
    print(f"\n{time.time() - t0:.0f} s; wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
