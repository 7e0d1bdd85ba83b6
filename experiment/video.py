"""Writing replays to files: ``save_video`` (GIF or MP4 by the extension), ``save_gif``
(an adaptive palette with the car colours kept exact) and ``save_mp4`` (H.264 through the
imageio-ffmpeg wheel), each atomic, headless, one frame per kept env step
(``experiment.replay.frame_indices``). The episodes are ``experiment.replay`` factories; the
renderer a ``jaxcross.view.render.Renderer`` or an ``experiment.replay.PairRenderer``."""

from __future__ import annotations

import contextlib
import io
import os
import tempfile
import warnings
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from jaxcross.io import atomic_write

VIDEO_FORMATS = (".gif", ".mp4")


def save_video(path, factories, every: int = 1, fps: int = 60, renderer=None):
    """:func:`save_gif` or :func:`save_mp4`, by the extension of ``path``."""
    save = save_mp4 if Path(path).suffix.lower() == ".mp4" else save_gif
    return save(path, factories, every, fps, renderer)


def _episode_frames(episodes, renderer, every: int) -> Iterator[np.ndarray]:
    """RGB frames of the episodes in turn, one per kept env step (:func:`frame_indices`)."""
    for episode in episodes:
        scene, done, shown = episode.scene(), False, -1
        while True:
            # one frame per kept env step; a drive that runs out ends without a new step
            if (episode.t % every == 0 or done) and episode.t != shown:
                shown = episode.t
                yield renderer.to_array(scene)
            if done:
                break
            scene, done = episode.tick(())


def _start_episodes(factories, every: int, renderer):
    os.environ["SDL_VIDEODRIVER"] = "dummy"  # never a window for a file
    from jaxcross.view.render import Renderer

    if every < 1:
        raise ValueError("every must be at least 1")
    renderer = renderer or Renderer()
    return [make() for make in factories], renderer


def save_mp4(path, factories, every: int = 1, fps: int = 60, renderer=None):
    """Render the episodes headless into an H.264 MP4 at ``path`` (written atomically), one
    frame per kept step at ``fps / every`` frames a second; same arguments and result as
    :func:`save_gif`."""
    import imageio.v2 as imageio

    episodes, renderer = _start_episodes(factories, every, renderer)
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".mp4")
    os.close(fd)
    count = 0
    try:
        # macro blocks of 8 px: the one and two panel frames (640x480, 1280x504) are encoded
        # at their own size, never rescaled.
        writer = imageio.get_writer(tmp, format="FFMPEG", fps=fps / every, codec="libx264",
                                    pixelformat="yuv420p", quality=8, macro_block_size=8,
                                    ffmpeg_log_level="error")
        with writer, warnings.catch_warnings():
            # JAX warns at any fork; subprocess forks in C and execs ffmpeg at once, so the
            # deadlock it warns of cannot happen.
            warnings.filterwarnings("ignore", r"os\.fork\(\) was called", RuntimeWarning)
            for rgb in _episode_frames(episodes, renderer, every):
                writer.append_data(rgb)
                count += 1
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    return count, [e.trajectory for e in episodes]


def _palette_image(first_frames: list[np.ndarray], extra=()):
    from PIL import Image

    from jaxcross.view.render import CAR_RGB

    # 240 colours fitted to the scenes (less the ``extra`` ones kept exactly), plus every car
    # body colour exactly (median cut alone turns a white car cream: it is a small part of the
    # picture).
    extra = [tuple(c) for c in extra]
    stacked = Image.fromarray(np.concatenate(first_frames, axis=0))
    n_fitted = 240 - len(extra)
    fitted = stacked.quantize(n_fitted, method=Image.Quantize.MEDIANCUT,
                              dither=Image.Dither.NONE)
    cars = [c for rgb in CAR_RGB.values() for c in (rgb, tuple(int(v * 0.8) for v in rgb))]
    fitted_palette = fitted.getpalette()[: n_fitted * 3]
    fitted_palette += [0] * (n_fitted * 3 - len(fitted_palette))  # fewer colours than asked
    palette = fitted_palette + [v for c in [*extra, *cars] for v in c]
    target = Image.new("P", (1, 1))
    target.putpalette(palette)
    return target


def _nudge(p_frame: np.ndarray, palette: np.ndarray, at=(-1, -1)) -> None:
    """Change one pixel (the bottom-right corner by default) to the nearest different colour:
    Pillow drops repeated frames, and the frame count must stay one per kept step."""
    idx = int(p_frame[at])
    d = ((palette.astype(int) - palette[idx].astype(int)) ** 2).sum(1)
    d[(palette == palette[idx]).all(1)] = 1 << 30
    p_frame[at] = int(np.argmin(d))


def save_gif(path, factories, every: int = 1, fps: int = 60, renderer=None):
    """Render the episodes headless into an animated GIF at ``path`` (written atomically).

    ``renderer``: a :class:`jaxcross.view.render.Renderer` (default) or a :class:`PairRenderer` for
    :class:`PairEpisode` factories. Returns ``(n_frames, trajectories)``; n_frames = sum of
    len(frame_indices(steps, every)), steps being a pair's longer episode.
    """
    from PIL import Image

    episodes, renderer = _start_episodes(factories, every, renderer)
    pal_img = _palette_image([renderer.to_array(e.scene()) for e in episodes],
                             getattr(renderer, "palette_extra", ()))
    palette = np.array(pal_img.getpalette()[: 256 * 3], np.uint8).reshape(-1, 3)
    nudge_at = getattr(renderer, "nudge_pixel", (-1, -1))
    count = [0]

    def frames() -> Iterator[Image.Image]:
        previous = None
        for rgb in _episode_frames(episodes, renderer, every):
            p = np.asarray(Image.fromarray(rgb).quantize(palette=pal_img,
                                                         dither=Image.Dither.NONE)).copy()
            if previous is not None and np.array_equal(p, previous):
                _nudge(p, palette, nudge_at)
            previous = p
            img = Image.fromarray(p, "P")
            img.putpalette(palette.tobytes())
            count[0] += 1
            yield img

    duration = max(20, int(round(1000 * every / fps / 10)) * 10)
    path = Path(path)
    gen = frames()
    first = next(gen)
    buffer = io.BytesIO()
    first.save(buffer, format="GIF", save_all=True, append_images=gen, duration=duration,
               loop=0, optimize=False, disposal=1)
    atomic_write(path, buffer.getvalue())
    return count[0], [e.trajectory for e in episodes]
