"""The clip cache: every real clip as canonical joints and 263 features, with labels and splits.

``build_cache(root, out)`` reads the archives of ``../shared/data`` in place (Bandai Namco datasets
1 and 2, CMU on the iClone rig), converts each BVH to canonical 22-joint motion at 20 fps
(``motion.convert``), extracts HumanML3D features, and writes one ``.npz`` per clip (no pickle)
plus ``index.json`` (clip id, source, take id, content, style, captions, split, frames, input
fingerprint) and ``stats.npz`` (Mean/Std from the train split only). Rebuilding is incremental:
a clip whose input fingerprint (archive member CRC-32 and size, conversion code version) is
unchanged is not converted again, and a build with nothing changed writes nothing.

Splits are by take (one BVH file = one take; a mirrored copy is made at train time, so no take is
in two splits) and deterministic (a stable hash of the clip id orders the takes). They are
stratified: takes are grouped by (dataset, content, style) and each group of 3 or more takes is
split 80/10/10 on its own; the single- and double-take groups of Bandai dataset 1 are pooled per
(dataset, style) and split the same way, so every style keeps test clips; CMU trials are split as
one pool. Mean and Std follow HumanML3D's per-group convention (``features.compute_mean_std``).
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import os
import re
import zipfile
from collections import Counter, defaultdict
from collections.abc import Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from morphostyle.errors import DataError
from morphostyle.motion.data import labels as L

CACHE_VERSION = 1  # bump when the cache layout or the conversion changes meaning
SPLITS = ("train", "val", "test")
SPLIT_FRACTIONS = (0.8, 0.1, 0.1)

BANDAI_ARCHIVES = {
    "bandai-1": Path("bandai-namco/dataset-1/data.zip"),
    "bandai-2": Path("bandai-namco/dataset-2/data.zip"),
}
CMU_ARCHIVE = Path("cmu-iclone/bvh.zip")
CMU_CSV = Path("cmu-iclone/CMU_data.csv")
_BANDAI_NAME = re.compile(r"^dataset-(?P<ds>[12])_(?P<content>[a-z-]+)_(?P<style>[a-z-]+)_(?P<take>\d{3})$")


@dataclass
class ClipSpec:
    """One input clip: where it is and what it is (before conversion)."""

    clip_id: str  # e.g. "bandai-2/walk_elderly_003", "cmu/002_01"
    dataset: str  # "bandai-1" | "bandai-2" | "cmu"
    archive: str  # path of the zip archive
    member: str  # member name of the BVH inside the archive
    take: str  # take id: the file stem
    content: str | None  # merged content label (None for CMU)
    style: str | None  # merged style label (None for CMU)
    source_content: str | None = None  # the dataset's own label
    source_style: str | None = None
    description: str | None = None  # CMU free-text description
    source_fps: float | None = None  # playback rate to assume when the file's frame time is wrong
    capture_fps: float | None = None  # CMU: the trial's true capture rate from CMU_data.csv
    fingerprint: str = ""
    captions: list[str] = field(default_factory=list)


def _stable_hash(text: str) -> int:
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "big")


def _conversion_version() -> str:
    """Hash of the code that defines what a cached clip contains."""
    here = Path(__file__).resolve().parents[1]  # motion/
    h = hashlib.sha256(str(CACHE_VERSION).encode())
    for name in ("bvh.py", "rigs.py", "convert.py", "features.py", "skeleton.py", "kinematics.py"):
        path = here / name
        if path.exists():
            h.update(path.read_bytes())
    return h.hexdigest()[:16]


# ---------------------------------------------------------------------------------- discovery

def discover(root: Path | str, limit_per_dataset: int | None = None) -> tuple[list[ClipSpec], list[dict]]:
    """List every clip under ``root`` (the shared data folder); returns (specs, problems)."""
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"data folder {root} does not exist", "pass --root pointing at shared/data")
    specs: list[ClipSpec] = []
    problems: list[dict] = []
    version = _conversion_version()
    found_any = False
    for dataset, rel in BANDAI_ARCHIVES.items():
        path = root / rel
        if not path.exists():
            problems.append({"clip_id": dataset, "reason": f"archive {path} not found"})
            continue
        found_any = True
        specs_ds = _discover_bandai(dataset, path, version, problems)
        specs += specs_ds[:limit_per_dataset] if limit_per_dataset else specs_ds
    path = root / CMU_ARCHIVE
    if path.exists():
        found_any = True
        specs_cmu = _discover_cmu(path, root / CMU_CSV, version, problems)
        specs += specs_cmu[:limit_per_dataset] if limit_per_dataset else specs_cmu
    else:
        problems.append({"clip_id": "cmu", "reason": f"archive {path} not found"})
    if not found_any:
        raise DataError(
            f"no dataset archive found under {root}",
            "expected bandai-namco/dataset-1/data.zip, bandai-namco/dataset-2/data.zip or cmu-iclone/bvh.zip",
        )
    return specs, problems


def _discover_bandai(dataset: str, path: Path, version: str, problems: list[dict]) -> list[ClipSpec]:
    specs = []
    try:
        zf = zipfile.ZipFile(path)
    except zipfile.BadZipFile as err:
        raise DataError(f"{path}: not a readable zip archive ({err})", "re-download the dataset") from err
    with zf:
        infos = {i.filename: i for i in zf.infolist()}
        for name, info in sorted(infos.items()):
            if not name.endswith(".bvh"):
                continue
            stem = Path(name).stem
            m = _BANDAI_NAME.match(stem)
            clip_id = f"{dataset}/{stem.split('_', 1)[1] if m else stem}"
            if not m:
                reason = f"file name {name} does not follow dataset-N_content_style_take"
                problems.append({"clip_id": clip_id, "reason": reason})
                continue
            try:
                content = L.merge_content(dataset, m["content"])
                style = L.merge_style(dataset, m["style"])
            except KeyError as err:
                problems.append({"clip_id": clip_id, "reason": f"unknown label {err} in {name}"})
                continue
            meta_name = name[:-4] + ".json"
            if meta_name in infos:
                try:
                    meta = json.loads(zf.read(meta_name))
                    if not {"content", "style"} <= set(meta):
                        raise ValueError("missing content/style keys")
                except (ValueError, json.JSONDecodeError) as err:
                    problems.append({"clip_id": clip_id, "reason": f"{meta_name}: bad label file ({err})"})
                    continue
            specs.append(ClipSpec(
                clip_id=clip_id, dataset=dataset, archive=str(path), member=name, take=stem,
                content=content, style=style, source_content=m["content"], source_style=m["style"],
                fingerprint=f"{info.CRC:08x}-{info.file_size}-{version}",
                captions=L.clip_captions(content, style),
            ))
    return specs


def read_cmu_table(csv_path: Path) -> dict[str, tuple[str, float]]:
    """CMU_data.csv -> {"SSS_TT": (description, capture fps)}."""
    table: dict[str, tuple[str, float]] = {}
    if not csv_path.exists():
        return table
    with open(csv_path, newline="", encoding="utf-8", errors="replace") as fh:
        for row in csv.DictReader(fh):
            try:
                key = f"{int(row['Subject']):03d}_{int(row['Trial #']):02d}"
                fps = float(row["framerate"]) if row.get("framerate") else 120.0
            except (KeyError, ValueError):
                continue
            table[key] = ((row.get("Motion Description") or "").strip(), fps)
    return table


def _discover_cmu(path: Path, csv_path: Path, version: str, problems: list[dict]) -> list[ClipSpec]:
    table = read_cmu_table(csv_path)
    specs = []
    with zipfile.ZipFile(path) as zf:
        for info in sorted(zf.infolist(), key=lambda i: i.filename):
            if not info.filename.endswith(".bvh"):
                continue
            stem = Path(info.filename).stem
            desc, capture_fps = table.get(stem, (None, None))
            if desc is None:
                problems.append({"clip_id": f"cmu/{stem}", "reason": "no row in CMU_data.csv (kept, no description)"})
            specs.append(ClipSpec(
                clip_id=f"cmu/{stem}", dataset="cmu", archive=str(path), member=info.filename, take=stem,
                content=None, style=None, description=desc,
                capture_fps=capture_fps, fingerprint=f"{info.CRC:08x}-{info.file_size}-{version}",
                captions=L.clip_captions(None, None, desc),
            ))
    return specs


# ------------------------------------------------------------------------------------- splits

def assign_splits(specs: Iterable[ClipSpec]) -> dict[str, str]:
    """Deterministic, stratified split by take (see the module docstring) -> {clip_id: split}."""
    groups: dict[tuple, list[ClipSpec]] = defaultdict(list)
    for s in specs:
        groups[(s.dataset, s.content, s.style)].append(s)
    pools: dict[tuple, list[ClipSpec]] = defaultdict(list)
    for key, members in groups.items():
        if key[0] == "cmu":
            pools[("cmu",)].extend(members)
        elif len(members) >= 3:
            pools[key].extend(members)
        else:
            pools[(key[0], "pooled", key[2])].extend(members)
    out: dict[str, str] = {}
    for key in sorted(pools, key=str):
        members = sorted(pools[key], key=lambda s: _stable_hash(s.take))
        n = len(members)
        n_val = int(round(n * SPLIT_FRACTIONS[1])) if n >= 3 else 0
        n_test = int(round(n * SPLIT_FRACTIONS[2])) if n >= 3 else 0
        n_val, n_test = max(n_val, 1 if n >= 3 else 0), max(n_test, 1 if n >= 3 else 0)
        for i, s in enumerate(members):
            out[s.clip_id] = "test" if i < n_test else "val" if i < n_test + n_val else "train"
    return out


# ---------------------------------------------------------------------------------- conversion

def _cache_path(out: Path, clip_id: str) -> Path:
    return out / "clips" / f"{clip_id}.npz"


def convert_clip(spec: ClipSpec) -> tuple[np.ndarray, np.ndarray]:
    """One clip -> (joints (T, 22, 3), features (T - 1, 263)) as float32."""
    from morphostyle.motion.convert import load_canonical
    from morphostyle.motion.features import extract_features

    motion = load_canonical((spec.archive, spec.member), fps=20.0, source_fps=spec.source_fps)
    positions = np.asarray(motion.positions, dtype=np.float64)  # (T, 22, 3)
    if len(positions) < 2:
        raise DataError(f"{spec.member}: only {len(positions)} frame(s) at 20 fps", "clip too short")
    feats, placed = extract_features(positions, return_positions=True)
    if not np.isfinite(feats).all():
        raise DataError(f"{spec.member}: conversion produced non-finite features")
    return placed.astype(np.float32), feats.astype(np.float32)


def _convert_many(specs: list[ClipSpec], out: str) -> list[tuple[str, int, str | None]]:
    """Worker: convert and write clips; returns (clip_id, frames, error) per clip."""
    results = []
    for spec in specs:
        try:
            joints, feats = convert_clip(spec)
            path = _cache_path(Path(out), spec.clip_id)
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(".tmp.npz")
            np.savez(tmp, joints=joints, features=feats)
            os.replace(tmp, path)
            results.append((spec.clip_id, len(joints), None))
        except Exception as err:  # noqa: BLE001 - every failure is reported per clip, never lost
            results.append((spec.clip_id, 0, f"{type(err).__name__}: {err}".split("\n")[0]))
    return results


@dataclass
class BuildReport:
    out: Path
    total: int
    converted: int
    reused: int
    failures: list[dict]
    seconds: float
    up_to_date: bool


def build_cache(
    root: Path | str,
    out: Path | str,
    jobs: int | None = None,
    limit_per_dataset: int | None = None,
    progress: bool = True,
    only: Iterable[str] | None = None,
) -> BuildReport:
    """Build or update the clip cache under ``out`` from the archives under ``root``.

    ``only`` restricts the conversion to these clip ids (small caches for tests); their splits are
    still assigned over every discovered clip, so they are the splits of the full cache.
    """
    import time

    from tqdm import tqdm

    t0 = time.perf_counter()
    root, out = Path(root), Path(out)
    specs, problems = discover(root, limit_per_dataset)
    splits = assign_splits(specs)
    if only is not None:
        wanted = set(only)
        unknown = sorted(wanted - {s.clip_id for s in specs})
        if unknown:
            raise DataError(f"unknown clip id(s): {', '.join(unknown[:5])}", "see 'morphostyle data info' for ids")
        specs = [s for s in specs if s.clip_id in wanted]
        problems = []
    out.mkdir(parents=True, exist_ok=True)
    index_path = out / "index.json"
    old: dict[str, dict] = {}
    if index_path.exists():
        try:
            prev = json.loads(index_path.read_text())
            if prev.get("cache_version") == CACHE_VERSION:
                old = {c["clip_id"]: c for c in prev.get("clips", [])}
        except (json.JSONDecodeError, KeyError, TypeError):
            old = {}
    todo, reused = [], {}
    for s in specs:
        prev_clip = old.get(s.clip_id)
        if prev_clip and prev_clip.get("fingerprint") == s.fingerprint and _cache_path(out, s.clip_id).exists():
            reused[s.clip_id] = prev_clip["frames"]
        else:
            todo.append(s)
    if not todo and old and set(old) == {s.clip_id for s in specs} and (out / "stats.npz").exists():
        if all(old[s.clip_id].get("split") == splits[s.clip_id] for s in specs):
            return BuildReport(out, len(specs), 0, len(reused), [], time.perf_counter() - t0, True)

    frames: dict[str, int] = dict(reused)
    failures = list(problems)
    jobs = max(1, jobs or (os.cpu_count() or 1))
    batches = [todo[i::max(1, min(jobs * 8, len(todo)))] for i in range(max(1, min(jobs * 8, len(todo))))]
    batches = [b for b in batches if b]
    bar = tqdm(total=len(todo), desc="converting clips", unit="clip", disable=not progress)
    if jobs == 1 or len(todo) <= 4:
        for batch in batches:
            for clip_id, n, err in _convert_many(batch, str(out)):
                _collect(clip_id, n, err, frames, failures)
                bar.update(1)
    else:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futures = [pool.submit(_convert_many, b, str(out)) for b in batches]
            for fut in as_completed(futures):
                for clip_id, n, err in fut.result():
                    _collect(clip_id, n, err, frames, failures)
                    bar.update(1)
    bar.close()

    clips = []
    for s in specs:
        if s.clip_id not in frames:
            continue
        entry = asdict(s)
        entry["archive"] = os.path.relpath(s.archive, root)
        entry.update(frames=frames[s.clip_id], split=splits[s.clip_id], path=f"clips/{s.clip_id}.npz")
        clips.append(entry)
    _write_stats(out, [c for c in clips if c["split"] == "train"])
    index = {
        "cache_version": CACHE_VERSION,
        "fps": 20.0,
        "feature_dim": 263,
        "root": str(root.resolve()),
        "styles": list(L.STYLES),
        "contents": list(L.CONTENTS),
        "clips": clips,
        "failures": failures,
    }
    tmp = index_path.with_suffix(".tmp")
    tmp.write_text(json.dumps(index, indent=1))
    os.replace(tmp, index_path)
    return BuildReport(out, len(specs), len(todo), len(reused), failures, time.perf_counter() - t0, False)


def _collect(clip_id: str, n: int, err: str | None, frames: dict, failures: list) -> None:
    if err is None:
        frames[clip_id] = n
    else:
        failures.append({"clip_id": clip_id, "reason": err})


def _write_stats(out: Path, train: list[dict]) -> None:
    from morphostyle.motion.features import compute_mean_std

    if not train:
        mean, std = np.zeros(263, np.float32), np.ones(263, np.float32)
    else:
        feats = [np.load(out / c["path"])["features"] for c in train]
        mean, std = compute_mean_std(feats)
    buf = io.BytesIO()
    np.savez(buf, mean=mean, std=std)
    (out / "stats.npz").write_bytes(buf.getvalue())


# ---------------------------------------------------------------------------------- reading

class ClipIndex:
    """Clip metadata (ids, labels, captions, splits) without arrays: what a cache's index says."""

    def __init__(self, clips: list[dict]) -> None:
        self.clips = clips
        self.by_id = {c["clip_id"]: c for c in clips}

    @classmethod
    def discover(cls, root: Path | str) -> ClipIndex:
        """The index a full build of ``root`` would write, from the archives' listings alone (seconds)."""
        specs, _ = discover(root)
        splits = assign_splits(specs)
        return cls([{**asdict(s), "split": splits[s.clip_id]} for s in specs])

    def split(self, name: str) -> list[dict]:
        if name not in SPLITS:
            raise DataError(f"unknown split {name!r}", f"use one of {', '.join(SPLITS)}")
        return [c for c in self.clips if c["split"] == name]


class ClipCache(ClipIndex):
    """Read access to a built cache: the index, per-clip arrays and the train Mean/Std."""

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)
        index_path = self.path / "index.json"
        if not index_path.exists():
            raise DataError(f"{self.path} is not a clip cache (no index.json)",
                            "build one with: morphostyle data build --root ../shared/data --out <dir>")
        try:
            self.index = json.loads(index_path.read_text())
        except json.JSONDecodeError as err:
            raise DataError(f"{index_path}: corrupt index ({err})", "rebuild the cache") from err
        if self.index.get("cache_version") != CACHE_VERSION:
            raise DataError(f"{self.path}: cache version {self.index.get('cache_version')} != {CACHE_VERSION}",
                            "rebuild it with morphostyle data build")
        super().__init__(self.index["clips"])

    def load(self, clip_id: str) -> dict[str, np.ndarray]:
        """{"joints": (T, 22, 3), "features": (T - 1, 263)} as float32 arrays."""
        clip = self.by_id[clip_id]
        with np.load(self.path / clip["path"], allow_pickle=False) as data:
            return {"joints": data["joints"], "features": data["features"]}

    def stats(self) -> tuple[np.ndarray, np.ndarray]:
        with np.load(self.path / "stats.npz", allow_pickle=False) as data:
            return data["mean"], data["std"]

    def summary(self) -> str:
        """Counts per split, per content and per style, as aligned text tables."""
        lines = [f"cache {self.path}: {len(self.clips)} clips, "
                 f"{sum(c['frames'] for c in self.clips)} frames at 20 fps, "
                 f"{len(self.index.get('failures', []))} problem(s)"]
        per_split = Counter(c["split"] for c in self.clips)
        per_ds = Counter((c["dataset"], c["split"]) for c in self.clips)
        lines.append("\nsplit    " + "".join(f"{d:>10}" for d in ("bandai-1", "bandai-2", "cmu")) + "     total")
        for sp in SPLITS:
            lines.append(f"{sp:<9}" + "".join(f"{per_ds[(d, sp)]:>10}" for d in ("bandai-1", "bandai-2", "cmu"))
                         + f"{per_split[sp]:>10}")
        for kind in ("content", "style"):
            counts = Counter((c[kind], c["split"]) for c in self.clips if c[kind] is not None)
            names = sorted({k for k, _ in counts})
            lines.append(f"\n{kind:<22}" + "".join(f"{sp:>7}" for sp in SPLITS))
            for name in names:
                lines.append(f"{name:<22}" + "".join(f"{counts[(name, sp)]:>7}" for sp in SPLITS))
        fails = self.index.get("failures", [])
        if fails:
            lines.append("\nproblems:")
            lines += [f"  {f['clip_id']}: {f['reason']}" for f in fails]
        return "\n".join(lines)
