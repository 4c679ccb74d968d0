"""Image writers of the headless renderer: a still PNG, a GIF, an MP4 or a folder of numbered PNGs.

``output_kind(path)`` says which an output path asks for (by its suffix; a path ending in ``/`` or
without a suffix is a folder) and ``open_writer(path, width, height, fps)`` checks that it can be
written and returns the writer: PNG (the last image added), GIF (Pillow), MP4 (H.264 through the
ffmpeg that ``imageio-ffmpeg`` ships, or the system's; ``ffmpeg_exe``) or the folder. Each takes
(H, W, 3) uint8 images with ``add`` and finishes the file on ``close``. Bad outputs raise
:class:`~morphostyle.errors.ConfigError`; a failing ffmpeg raises :class:`~morphostyle.errors.DataError`.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np

from morphostyle.errors import ConfigError, DataError

IMAGE_SUFFIXES = (".png", ".gif", ".mp4")


class Writer:
    """Takes images one by one (``add``) and finishes its file on ``close``."""

    def add(self, image: np.ndarray) -> None:  # (H, W, 3) uint8
        raise NotImplementedError

    def close(self) -> None:
        pass


class _PngWriter(Writer):
    def __init__(self, path: Path) -> None:
        self.path, self.image = path, None

    def add(self, image: np.ndarray) -> None:
        self.image = image

    def close(self) -> None:
        from PIL import Image

        if self.image is not None:
            Image.fromarray(self.image).save(self.path)


class _GifWriter(Writer):
    def __init__(self, path: Path, fps: float) -> None:
        self.path, self.fps, self.frames = path, fps, []

    def add(self, image: np.ndarray) -> None:
        from PIL import Image

        self.frames.append(Image.fromarray(image).quantize(colors=128, method=Image.Quantize.MEDIANCUT, dither=0))

    def close(self) -> None:
        if self.frames:
            ms = max(20, int(round(1000.0 / self.fps / 10.0)) * 10)  # GIF delays are in 10 ms steps
            self.frames[0].save(self.path, save_all=True, append_images=self.frames[1:], duration=ms, loop=0,
                                optimize=False, disposal=1)


class _DirWriter(Writer):
    def __init__(self, path: Path) -> None:
        self.path, self.count = path, 0

    def add(self, image: np.ndarray) -> None:
        from PIL import Image

        Image.fromarray(image).save(self.path / f"frame_{self.count:05d}.png", compress_level=1)
        self.count += 1


def ffmpeg_exe() -> str | None:
    """The ffmpeg that imageio-ffmpeg ships, else the system's, else None."""
    try:
        import imageio_ffmpeg

        return imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError):
        return shutil.which("ffmpeg")


class _Mp4Writer(Writer):
    def __init__(self, path: Path, width: int, height: int, fps: float) -> None:
        import subprocess

        exe = ffmpeg_exe()
        if exe is None:
            raise ConfigError("no ffmpeg to write .mp4 with",
                              hint="pip install imageio-ffmpeg (a project dependency) or apt-get install ffmpeg; "
                                   "or write a .gif or a folder of frames")
        cmd = [exe, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{width}x{height}",
               "-r", f"{fps:g}", "-i", "-", "-c:v", "libx264", "-pix_fmt", "yuv420p", "-crf", "20",
               "-preset", "veryfast", "-movflags", "+faststart", str(path)]
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stderr=subprocess.PIPE)
        self.path = path

    def add(self, image: np.ndarray) -> None:
        try:
            self.proc.stdin.write(np.ascontiguousarray(image).tobytes())
        except BrokenPipeError as err:
            raise DataError(f"ffmpeg stopped while writing {self.path}: {self._stderr()}") from err

    def _stderr(self) -> str:
        return (self.proc.stderr.read() or b"").decode(errors="replace").strip()

    def close(self) -> None:
        if self.proc.stdin and not self.proc.stdin.closed:
            try:
                self.proc.stdin.close()
            except BrokenPipeError:
                pass
        rc = self.proc.wait()
        if rc != 0:
            raise DataError(f"ffmpeg failed to write {self.path} (exit {rc}): {self._stderr()}")


def output_kind(output: str) -> str:
    """'png', 'gif', 'mp4' or 'dir' for an output path."""
    suffix = Path(output).suffix.lower()
    if output.endswith(("/", os.sep)) or os.path.isdir(output) or not suffix:
        return "dir"
    if suffix in IMAGE_SUFFIXES:
        return suffix[1:]
    raise ConfigError(f"cannot write {output}: unknown output kind {suffix}",
                      hint="write .mp4, .gif, .png, or a folder (a path ending in /)")


def open_writer(output: str, width: int, height: int, fps: float) -> Writer:
    """A writer for ``output`` after checking that it can be written."""
    kind = output_kind(output)
    path = Path(output)
    if kind == "dir":
        if path.exists() and not path.is_dir():
            raise ConfigError(f"cannot write frames to {output}: it is a file")
        if not path.parent.is_dir() and not path.exists():
            raise ConfigError(f"cannot write frames to {output}: folder {path.parent} does not exist")
        path.mkdir(exist_ok=True)
        return _DirWriter(path)
    if not path.parent.is_dir():
        raise ConfigError(f"cannot write {output}: folder {path.parent} does not exist",
                          hint="create the folder first or pick another output path")
    if path.is_dir():
        raise ConfigError(f"cannot write {output}: it is a folder")
    if not os.access(path.parent, os.W_OK):
        raise ConfigError(f"cannot write {output}: folder {path.parent} is not writable")
    if kind == "png":
        return _PngWriter(path)
    if kind == "gif":
        return _GifWriter(path, fps)
    if width % 2 or height % 2:
        raise ConfigError(f"an .mp4 needs an even width and height, got {width}x{height}")
    return _Mp4Writer(path, width, height, fps)
