"""``morphostyle serve | stream | vmc | record | broker | replay | export | bench | fuzz``: the runtime's commands.

Each handler imports what it needs (torch, zmq) when it runs, so ``morphostyle --help`` stays fast.
``serve`` runs a worker until SIGINT/SIGTERM (frames already computed are sent, sockets closed with a
bounded linger); the others are clients of a running worker (``bench`` and ``fuzz`` start their
own in-process worker on free loopback ports).
"""

from __future__ import annotations

import argparse
import json
import sys

from morphostyle.errors import ConfigError


def _stylizer(args: argparse.Namespace):
    from morphostyle.runtime.native import bound_native_caches

    bound_native_caches()  # before the process's first convolution
    import torch

    from morphostyle.model.infer.stylizer import Stylizer, StylizerConfig

    if getattr(args, "threads", None):
        torch.set_num_threads(args.threads)
    cfg = StylizerConfig(device=args.device, precision=getattr(args, "precision", "fp32"))
    if args.untrained:
        return Stylizer.untrained(config=cfg)
    weights = getattr(args, "weights", None)
    return Stylizer.load(weights, config=cfg) if weights else Stylizer.load(config=cfg)


def cmd_serve(args: argparse.Namespace) -> int:
    import signal

    from morphostyle.protocol.session import SessionWriter
    from morphostyle.runtime.config import WorkerConfig
    from morphostyle.runtime.worker import Worker

    st = _stylizer(args)
    cfg = WorkerConfig(bind=args.bind, pub=None if args.no_pub else args.pub, max_batch=args.max_batch,
                       heartbeat_s=args.heartbeat, curve_secret=args.curve_secret, curve_allow=args.curve_allow,
                       insecure=args.insecure, pub_hwm_frames=args.pub_hwm_frames,
                       batch_budget_s=args.batch_budget_ms / 1000.0,
                       batch_budget_live_s=max(args.batch_budget_live_ms, args.batch_budget_ms) / 1000.0,
                       stream_window=args.stream_window)
    session = None
    if args.record:
        session = SessionWriter(args.record, meta={"checkpoint": st.checkpoint_id, "device": str(st.device),
                                                   "recorder": "morphostyle serve --record"})
    worker = Worker(st, cfg, session=session).start()
    signal.signal(signal.SIGINT, lambda *_: worker.stop())
    signal.signal(signal.SIGTERM, lambda *_: worker.stop())
    print(json.dumps({"event": "listening", "endpoint": worker.endpoint, "pub": worker.pub_endpoint}), flush=True)
    try:
        worker.serve_forever()
    finally:
        if session is not None:
            session.close()
    return 0


def cmd_keys(args: argparse.Namespace) -> int:
    from morphostyle.runtime.auth import make_keys

    paths = make_keys(args.folder, tuple(args.client or ["client"]))
    print(json.dumps({k: str(v) for k, v in paths.items()}))
    return 0


def cmd_stream(args: argparse.Namespace) -> int:
    from morphostyle.runtime.play import PlayConfig, play

    cfg = PlayConfig(endpoint=args.connect, style=args.style, body=args.body, alpha=args.alpha,
                     caption=args.caption, mode=args.mode, hop=args.hop, lookahead=args.lookahead,
                     window=args.window, rate=args.rate, source=args.source, stream=args.stream_id,
                     fps=args.fps, rest=args.rest, names=args.names)
    report = play(args.input, args.output, cfg)
    print(json.dumps({"output": args.output, **{k: round(v, 4) for k, v in report.items()}}))
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from morphostyle.runtime.export import collect, frames_from_session, salvage_session, stream_fps, write_outputs

    salvage = records = None
    if args.salvage:
        records, salvage = salvage_session(args.session)
        print(salvage.summary(), file=sys.stderr)
    sid, frames = frames_from_session(args.session, args.stream, records=records)
    gaps: list[tuple[int, int]] | None = [] if args.salvage else None
    data = collect(frames, gaps)
    # the source's rate by default; a salvaged stream with gaps stays at the model's 20 fps (no slerp across a gap)
    fps = args.fps if args.fps is not None else (None if gaps else stream_fps(args.session, sid, records))
    write_outputs(data, args.output, fps, args.rest, args.names)
    out = {"stream": sid, "frames": int(len(data["frame_index"])), "output": args.output}
    if salvage is not None:
        out["salvage"] = {**salvage.as_dict(), "frame_gaps": gaps}
    print(json.dumps(out))
    return 0


def cmd_record(args: argparse.Namespace) -> int:
    from morphostyle.runtime.record import Recorder

    rec = Recorder(args.output, listen=args.listen, connect=args.connect, pub=args.pub, overwrite=args.force)
    print(json.dumps({"event": "recording", "listen": rec.endpoint, "output": args.output}), flush=True)
    rec.run(duration=args.duration, install_signals=True)
    print(json.dumps({"event": "recorded", "records": rec.writer.records}))
    return 0


def cmd_broker(args: argparse.Namespace) -> int:
    from morphostyle.runtime.broker import Broker

    broker = Broker(args.worker, bind=args.bind, pub=None if args.no_pub else args.pub, insecure=args.insecure,
                    connect_timeout=args.connect_timeout)
    print(json.dumps({"event": "listening", "endpoint": broker.endpoint, "pub": broker.pub_endpoint,
                      "workers": broker.workers}), flush=True)
    broker.run(install_signals=True)
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    from morphostyle.runtime.replay import replay

    report = replay(args.session, args.connect, speed=args.speed, verify=args.verify, atol=args.atol)
    print(json.dumps(report.as_dict()))
    return 0 if (report.ok or not args.verify) else 1


def cmd_vmc(args: argparse.Namespace) -> int:
    from morphostyle.runtime.vmc import VmcBridge

    host, _, port = args.osc.rpartition(":")
    from morphostyle.protocol.playout import PlayoutConfig

    if not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError(f"--osc {args.osc!r} has no valid port", "give HOST:PORT, e.g. 127.0.0.1:39539")
    if not (args.rate == 0 or 1 <= args.rate <= 1000):
        raise ConfigError(f"--rate {args.rate} is out of range", "give 1 to 1000 bundles per second, or 0 (unpaced)")
    try:
        playout = PlayoutConfig(rate=args.rate or 60.0, delay_s=args.delay, max_delay_s=max(args.delay, 1.5),
                                extrapolate_s=args.extrapolate_ms / 1000.0)
    except ValueError:
        raise ConfigError(f"--delay {args.delay} or --extrapolate-ms {args.extrapolate_ms} is out of range",
                          "give --delay 0 to 60 seconds and --extrapolate-ms 0 to 250") from None
    bridge = VmcBridge(args.pub, host or "127.0.0.1", int(port), stream=args.stream, names=args.names,
                       rate=args.rate, playout=playout)
    print(json.dumps({"event": "bridging", "pub": args.pub, "osc": args.osc, "stream": args.stream,
                      "rate": args.rate}), flush=True)
    bridge.run(duration=args.duration, install_signals=True)
    print(json.dumps({"event": "done", "bundles": bridge.bundles, "playout": bridge.playout_stats(),
                      "late_ticks": bridge.late_ticks}))
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from morphostyle.runtime.native import bound_native_caches

    bound_native_caches()  # the benchmarked worker runs as ``serve`` runs it
    from morphostyle.runtime.bench import BenchConfig, run_bench, run_soak

    if args.workers:
        from morphostyle.runtime.cluster_bench import ClusterBenchConfig, run_cluster_bench, table

        if args.workers < 1 or args.workers > 64:
            raise ConfigError(f"--workers {args.workers} is out of range", "give 1 to 64 worker processes")
        r = run_cluster_bench(ClusterBenchConfig(workers=args.workers, streams=args.streams, seconds=args.seconds,
                                                 quick=args.quick, untrained=args.untrained))
        print(table(r))
        if args.json:
            with open(args.json, "w") as f:
                json.dump(r, f, indent=1)
        return 0 if r["ok"] else 1
    if args.soak:
        soak = run_soak(streams=args.streams, seconds=args.seconds, device=args.device)
        print(json.dumps(soak))
        return 0 if soak["ok"] else 1
    if not 1 <= args.live_workers <= 64:
        raise ConfigError(f"--live-workers {args.live_workers} is out of range", "give 1 to 64 worker processes")
    report = run_bench(BenchConfig(seconds=args.seconds, streams=args.streams, quick=args.quick,
                                   device=args.device, weights=args.weights, serve_workers=args.live_workers))
    print(report.table())
    if args.json:
        with open(args.json, "w") as f:
            json.dump(report.rows, f, indent=1)
    return 0 if report.ok else 1


def cmd_fuzz(args: argparse.Namespace) -> int:
    from morphostyle.runtime.fuzz import run_fuzz

    report = run_fuzz(count=args.count, seed=args.seed, max_seconds=args.max_seconds)
    print(json.dumps(report))
    return 0 if report["healthy_ok"] else 1


def register(sub: argparse._SubParsersAction) -> None:
    from morphostyle.motion.output import add_output_options
    from morphostyle.runtime.config import WorkerConfig

    p = sub.add_parser("serve", help="run the streaming worker (ROUTER + PUB on 127.0.0.1)")
    p.add_argument("--bind", default="tcp://127.0.0.1:5555", help="ROUTER endpoint (clients connect a DEALER)")
    p.add_argument("--pub", default="tcp://127.0.0.1:5556", help="PUB endpoint (frames of every stream)")
    p.add_argument("--no-pub", action="store_true", help="no PUB socket")
    p.add_argument("--untrained", action="store_true", help="a randomly initialised model (before training)")
    p.add_argument("--weights", default=None,
                   help="a folder of checkpoints (style + presets, optionally a backbone; the rest from the shipped "
                        "weights), or a shipped variant by name (e.g. paper-design, the paper's design of the "
                        "style branch)")
    p.add_argument("--device", default="auto", help="auto (CUDA when available), cpu or cuda")
    p.add_argument("--max-batch", type=int, default=32, help="model windows per forward pass")
    p.add_argument("--batch-budget-ms", type=float, default=WorkerConfig.batch_budget_s * 1000.0,
                   help="while a stream-mode (live) stream is open: one batch's estimated milliseconds (model + "
                        "finishing); the worker reads its sockets between batches, so a live window waits about one "
                        "batch (default %(default)g; 0: no time bound; with only chunk streams open a batch is "
                        "--max-batch windows)")
    p.add_argument("--batch-budget-live-ms", type=float, default=WorkerConfig.batch_budget_live_s * 1000.0,
                   help="the same bound while stream-mode windows fill the batch: a wave of live windows that arrived "
                        "together runs as one batch up to this (default %(default)g; at least --batch-budget-ms)")
    p.add_argument("--stream-window", type=int, default=WorkerConfig.stream_window,
                   help="stream mode (live): feature rows (20 fps) one model window spans, at least hop + lookahead; "
                        "shorter is cheaper per hop (default %(default)s; see docs/runtime.md 'live window')")
    p.add_argument("--precision", choices=("fp32", "bf16"), default="fp32",
                   help="forward passes in fp32 (default, exact) or under bfloat16 autocast (faster on CPUs with "
                        "AVX512-BF16/AMX; outputs move by a few mm, see docs/runtime.md)")
    p.add_argument("--heartbeat", type=float, default=5.0, help="heartbeat interval declared in welcome (s)")
    p.add_argument("--threads", type=int, default=1,
                   help="torch CPU threads (default 1: on the 2-core test machine 2 threads made a batch-1 forward "
                        "8x slower; for more cores, run more workers behind `morphostyle broker`)")
    p.add_argument("--record", default=None, help="also write every message to this session file")
    p.add_argument("--curve-secret", default=None, help="CURVE: the server's .key_secret (morphostyle keys)")
    p.add_argument("--curve-allow", default=None, help="CURVE: folder of allowed client public keys")
    p.add_argument("--insecure", action="store_true", help="allow a non-loopback bind without CURVE (warns)")
    p.add_argument("--pub-hwm-frames", type=int, default=4096, help="output frames queued per PUB subscriber")
    p.set_defaults(func=cmd_serve)

    p = sub.add_parser("keys", help="make CURVE keys: server and client key pairs, and an allow-list folder")
    p.add_argument("folder")
    p.add_argument("--client", action="append", default=None, help="client name (repeat; default: client)")
    p.set_defaults(func=cmd_keys)

    p = sub.add_parser("stream", help="play a BVH into a worker and write the stylised output")
    p.add_argument("input", help="BVH file or archive.zip::member.bvh")
    p.add_argument("-o", "--output", required=True, help="output .bvh or .npz")
    p.add_argument("--style", default="proud")
    p.add_argument("--body", default="neutral", help="body preset or description")
    p.add_argument("--alpha", type=float, default=None,
                   help="stylisation strength in [0, 2] (default: the worker's model default, welcome.alpha_default)")
    p.add_argument("--caption", default=None)
    p.add_argument("--mode", choices=("chunk", "stream"), default="chunk")
    p.add_argument("--hop", type=int, default=None)
    p.add_argument("--lookahead", type=int, default=None)
    p.add_argument("--window", type=int, default=3, help="source frames per message")
    p.add_argument("--rate", choices=("native", "max"), default="native")
    p.add_argument("--source", choices=("declared", "canonical"), default="declared")
    p.add_argument("--stream-id", default="play-1")
    p.add_argument("--connect", default="tcp://127.0.0.1:5555")
    add_output_options(p)
    p.set_defaults(func=cmd_stream)

    p = sub.add_parser("vmc", help="bridge a stream's frames to VMC (OSC over UDP, Unity bones)")
    p.add_argument("--pub", default="tcp://127.0.0.1:5556", help="the worker's PUB endpoint")
    p.add_argument("--stream", default=None, help="stream id (default: every stream)")
    p.add_argument("--osc", default="127.0.0.1:39539", help="VMC receiver host:port")
    p.add_argument("--names", default="unity", help="bone names: unity (HumanBodyBones), mixamo, smpl, or a JSON "
                   "file mapping every canonical joint to the avatar's bone")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    p.add_argument("--rate", type=float, default=60.0,
                   help="bundles per second per stream, paced and interpolated (0: one per frame as it comes)")
    p.add_argument("--delay", type=float, default=0.1,
                   help="seconds the jitter buffer waits before the first frame plays (it learns more if needed)")
    p.add_argument("--extrapolate-ms", dest="extrapolate_ms", type=float, default=0.0,
                   help="predict up to this far past the newest frame (0-250 ms; 50 = one frame period plays each "
                        "message as it arrives: 50 ms less latency, a small faded correction when it was wrong)")
    p.set_defaults(func=cmd_vmc)

    p = sub.add_parser("record", help="proxy clients to a worker and write every message to a session file")
    p.add_argument("-o", "--output", required=True)
    p.add_argument("--listen", default="tcp://127.0.0.1:5557", help="where clients connect instead")
    p.add_argument("--connect", default="tcp://127.0.0.1:5555", help="the worker's ROUTER")
    p.add_argument("--pub", default=None, help="the worker's PUB endpoint (also record its messages)")
    p.add_argument("--duration", type=float, default=None)
    p.add_argument("--force", action="store_true", help="overwrite the output")
    p.set_defaults(func=cmd_record)

    p = sub.add_parser("broker", help="one endpoint in front of N workers (streams placed on the least loaded)")
    p.add_argument("--worker", action="append", required=True, help="a worker's ROUTER endpoint (repeatable)")
    p.add_argument("--bind", default="tcp://127.0.0.1:5565", help="ROUTER endpoint clients connect to")
    p.add_argument("--pub", default="tcp://127.0.0.1:5566", help="XPUB endpoint: the frames of every worker")
    p.add_argument("--no-pub", action="store_true", help="no frame fan-in")
    p.add_argument("--insecure", action="store_true", help="allow a non-loopback bind (the broker has no CURVE)")
    p.add_argument("--connect-timeout", type=float, default=30.0, help="seconds to wait for each worker's hello")
    p.set_defaults(func=cmd_broker)

    p = sub.add_parser("replay", help="re-send a session's inputs to a worker; --verify compares the outputs")
    p.add_argument("session")
    p.add_argument("--connect", default="tcp://127.0.0.1:5555")
    p.add_argument("--speed", default="max", help="1 (recorded timing), any factor, or max")
    p.add_argument("--verify", action="store_true")
    p.add_argument("--atol", type=float, default=1e-4, help="float tolerance of --verify (0: bitwise)")
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser("export", help="write a recorded stream's output as BVH or .npz")
    p.add_argument("session")
    p.add_argument("-o", "--output", required=True)
    p.add_argument("--stream", default=None)
    p.add_argument("--salvage", action="store_true",
                   help="a damaged session: keep every readable record, say what was dropped")
    add_output_options(p, fps_default="the recorded stream's source rate")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("bench", help="latency and throughput of the worker beside a naive baseline")
    p.add_argument("--seconds", type=float, default=20.0, help="seconds of motion per stream")
    p.add_argument("--streams", type=int, default=10, help="concurrent streams of the socket run")
    p.add_argument("--device", default="auto")
    p.add_argument("--quick", action="store_true", help="a short run (tests)")
    p.add_argument("--json", default=None, help="also write the rows here")
    p.add_argument("--workers", type=int, default=0,
                   help="benchmark a broker in front of N worker processes beside one worker: capacity, "
                        "broker overhead, failover (runtime/cluster_bench.py)")
    p.add_argument("--untrained", action="store_true", help="with --workers: the untrained model (same compute)")
    p.add_argument("--weights", default=None, help="a checkpoint folder instead of the shipped weights")
    p.add_argument("--live-workers", dest="live_workers", type=int, default=1,
                   help="the live row's serve processes: 1 (default) or a broker in front of N (one per core)")
    p.add_argument("--soak", action="store_true",
                   help="a soak run instead: --streams streams for --seconds; lost/reordered frames, RSS")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("fuzz", help="malformed messages at a worker beside a healthy stream")
    p.add_argument("--count", type=int, default=100_000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-seconds", type=float, default=600.0)
    p.set_defaults(func=cmd_fuzz)


if __name__ == "__main__":  # pragma: no cover
    print("use: morphostyle serve|stream|vmc|record|replay|export|bench|fuzz", file=sys.stderr)
