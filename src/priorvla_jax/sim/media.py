"""Pictures of an evaluation: the success-rate bar plot (PIL) and rollout videos (mp4, by imageio-ffmpeg's
ffmpeg binary)."""

from __future__ import annotations

import importlib.util
import pathlib
import subprocess

import numpy as np


def video_support() -> str | None:
    """None if mp4 videos can be written, else why not."""
    if importlib.util.find_spec("imageio") is None or importlib.util.find_spec("imageio_ffmpeg") is None:
        return "rollout videos need `imageio` and `imageio-ffmpeg` (pip install imageio imageio-ffmpeg)"
    return None


def write_video(path: pathlib.Path, frames: list[np.ndarray], fps: float) -> None:
    """An H.264 mp4 of frames [H, W, 3] uint8 playing at `fps` (the benchmark's control rate: real time).

    ffmpeg is started without running Python in the child (no preexec_fn, process_group instead), so
    CPython neither forks with its at-fork hooks (JAX warns that a fork of its threads may deadlock) nor runs
    code between fork and exec; imageio's writer passes os.setpgrp as preexec_fn, which does both."""
    from imageio_ffmpeg import get_ffmpeg_exe

    if not frames:
        raise ValueError(f"no frames to write to {path}")
    h, w = np.asarray(frames[0]).shape[:2]
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cmd = [get_ffmpeg_exe(), "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{w}x{h}",
           "-framerate", f"{fps}", "-i", "-", "-an", "-vcodec", "libx264", "-pix_fmt", "yuv420p",
           # yuv420p needs even sizes: pad (black) rather than rescale, so pixels stay the policy's.
           "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-r", f"{fps}", str(path)]
    # process_group=0: the encoder is not interrupted by the user's Ctrl-C to the evaluation, as imageio's.
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            process_group=0)
    try:
        for i, frame in enumerate(frames):
            frame = np.asarray(frame)
            if frame.shape != (h, w, 3) or frame.dtype != np.uint8:
                raise ValueError(f"video {path}: frame {i} is {frame.dtype} {frame.shape}, expected uint8 ({h}, {w}, 3)")
            proc.stdin.write(np.ascontiguousarray(frame).tobytes())
        proc.stdin.close()
        err = proc.stderr.read().decode(errors="replace")
        if proc.wait() != 0:
            raise RuntimeError(f"ffmpeg failed writing {path} (exit {proc.returncode}): {err.strip()}")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


_COLOURS = {"easy": (70, 130, 180), "hard": (205, 92, 92)}


def plot_success_rates(summary: list[dict], path: pathlib.Path, title: str = "Success rate (95% Wilson interval)") -> None:
    """Bar plot with PIL: one bar per task x mode, Wilson intervals as error bars, labelled."""
    from PIL import Image, ImageDraw, ImageFont

    font = ImageFont.load_default()
    bar_w, gap, left, right, top, bottom, plot_h = 70, 30, 60, 20, 40, 60, 300
    width = max(360, left + right + len(summary) * (bar_w + gap) + gap)
    img = Image.new("RGB", (width, top + plot_h + bottom), "white")
    draw = ImageDraw.Draw(img)
    y_of = lambda v: top + plot_h - v * plot_h  # noqa: E731
    draw.text((left, 12), title, fill="black", font=font)
    for tick in np.linspace(0, 1, 6):
        y = y_of(tick)
        draw.line([(left - 4, y), (width - right, y)], fill=(220, 220, 220) if tick > 0 else "black")
        draw.text((8, y - 6), f"{tick:.0%}", fill="black", font=font)
    draw.line([(left, top), (left, top + plot_h)], fill="black")
    for i, row in enumerate(summary):
        x0 = left + gap + i * (bar_w + gap)
        xc = x0 + bar_w / 2
        draw.rectangle([x0, y_of(row["rate"]), x0 + bar_w, y_of(0)], fill=_COLOURS.get(row["mode"], (120, 120, 120)))
        lo, hi = y_of(row["wilson_low"]), y_of(row["wilson_high"])
        draw.line([(xc, lo), (xc, hi)], fill="black", width=2)
        for y in (lo, hi):
            draw.line([(xc - 8, y), (xc + 8, y)], fill="black", width=2)
        draw.text((x0, hi - 14), f"{row['rate']:.0%} ({row['successes']}/{row['n']})", fill="black", font=font)
        draw.text((x0, top + plot_h + 6), row["task"], fill="black", font=font)
        draw.text((x0, top + plot_h + 20), row["mode"], fill="black", font=font)
    img.save(path)
