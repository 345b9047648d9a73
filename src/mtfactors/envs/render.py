"""Pictures of the lake: RGB frames drawn with numpy, and animated GIFs.

A frame shows the lake (blue) inside its shore (sand), the goal disc (green),
every object as a disc coloured by its type, the boat (black, with a white
line along its velocity), and a line between every factor and the factors in
its dependency tuple ``g_f(s)`` (the interactions of this step), drawn on
top of the discs. Objects are
drawn with radius ``radius / 2``, so two discs touch exactly when the objects
interact. A bar along the bottom shows the elapsed share of ``max_steps``.

Drawing is plain numpy on an ``(H, W, 3)`` uint8 array (no display, no GUI
backend); :func:`save_gif` writes frames with Pillow, atomically.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from .._io import atomic_write
from .._validation import StrPath, check_int, check_states

if TYPE_CHECKING:
    from .lake import LakeCrossing

#: RGB colour of each type: 0 = boat, then the four object types.
TYPE_COLOURS = np.array(
    [
        [20, 20, 20],     # boat
        [240, 200, 40],   # type 1: lightest (inertia 0.01)
        [60, 170, 80],    # type 2
        [200, 90, 40],    # type 3
        [130, 60, 160],   # type 4: heaviest (inertia 0.6)
    ],
    dtype=np.uint8,
)
_WATER = np.array([170, 205, 235], dtype=np.uint8)
_SHORE = np.array([225, 205, 160], dtype=np.uint8)
_GOAL = np.array([150, 220, 150], dtype=np.uint8)
_LINK = np.array([220, 30, 30], dtype=np.uint8)
_WHITE = np.array([255, 255, 255], dtype=np.uint8)


def _type_colour(types):
    """Colours for any number of types (cycling after the fifth)."""
    extra = (types - 1) % (len(TYPE_COLOURS) - 1) + 1
    return TYPE_COLOURS[np.where(types < len(TYPE_COLOURS), types, extra)]


def render_frame(domain: LakeCrossing, state: ArrayLike, *, step: int | None = None, pixels: int = 400,
                 margin: float = 10.0, legend: bool = False) -> np.ndarray:
    """Draw one state of the lake.

    Parameters
    ----------
    domain : LakeCrossing
    state : array of shape (n_factors, 5)
    step : int, optional
        Elapsed steps, drawn as a progress bar of ``domain.max_steps``.
    pixels : int, default 400
        Side of the square picture of the lake plus its margin.
    margin : float, default 10
        Shore drawn around the lake, in lake units (the boat can be just
        outside the lake on its last step).
    legend : bool, default False
        Add a strip below the lake with the colour key: the boat, each
        object type (with its inertia) and the interaction lines.

    Returns
    -------
    ndarray of uint8, shape (pixels, pixels, 3), or (pixels + LEGEND_HEIGHT, pixels, 3) with ``legend``
    """
    state = check_states(state, domain.n_factors, domain.factor_dim, "state")
    if state.ndim != 2:
        raise ValueError(f"state must have shape ({domain.n_factors}, {domain.factor_dim}), got {state.shape}")
    pixels = check_int(pixels, "pixels", minimum=32, maximum=4096)
    p = domain.params
    scale = pixels / (p.size + 2 * margin)

    def to_pixels(b, d):  # lake coordinates -> (column, row); d grows upwards
        return (np.asarray(b) + margin) * scale, (p.size + margin - np.asarray(d)) * scale

    image = _background(p, pixels, float(margin)).copy()
    columns, rows_f = to_pixels(state[:, 0], state[:, 1])
    colours = _type_colour(domain.object_types)
    disc = max(p.radius / 2 * scale, 1.0)
    for f in range(1, domain.n_factors):
        _disc(image, columns[f], rows_f[f], disc, colours[f])
    _disc(image, columns[0], rows_f[0], 1.6 * disc, colours[0])
    # Interaction links on top of the discs (the discs of interacting factors overlap).
    dependency = domain.dependency(state)
    for f, row in enumerate(dependency):
        for g in row[1:]:
            if g >= 0 and (g > f or f not in dependency[g]):  # each pair once
                _line(image, columns[f], rows_f[f], columns[g], rows_f[g], _LINK)
    speed = np.hypot(state[0, 2], state[0, 3])
    if speed > 1e-12:
        length = 1.6 * disc
        _line(image, columns[0], rows_f[0], columns[0] + length * state[0, 2] / speed,
              rows_f[0] - length * state[0, 3] / speed, _WHITE)
    if step is not None:
        step = check_int(step, "step", minimum=0)
        filled = int(round(pixels * min(step / domain.max_steps, 1.0)))
        image[-4:, :filled] = colours[0]
    if legend:
        image = np.concatenate([image, _legend(domain, pixels)], axis=0)
    return image


#: Height in pixels of the colour key that ``render_frame(..., legend=True)`` adds below the lake.
LEGEND_HEIGHT = 16


def _legend(domain, pixels):
    """The colour key strip: a swatch and a label per kind of disc, and the interaction line."""
    from PIL import Image, ImageDraw

    strip = np.empty((LEGEND_HEIGHT, pixels, 3), dtype=np.uint8)
    strip[:] = _SHORE
    canvas = Image.fromarray(strip)
    draw = ImageDraw.Draw(canvas)
    inertia = domain.params.inertia
    types = range(1, domain.n_types + 1)
    colours = [TYPE_COLOURS[0], *(_type_colour(np.array([t]))[0] for t in types), _LINK]
    # the longest labels that fit the width: with the inertia, "type k", or the type's number alone
    for labels in (["boat", *(f"type {t} ({inertia[t]:g})" for t in types), "link"],
                   ["boat", *(f"type {t}" for t in types), "link"],
                   ["boat", *(str(t) for t in types), "link"]):
        if sum(14 + draw.textlength(label) for label in labels) <= pixels - 3:
            break
    x = 3
    for label, colour in zip(labels, colours, strict=True):
        if x > pixels - 10:
            break
        draw.rectangle([x, 4, x + 7, 11], fill=tuple(int(c) for c in colour))
        draw.text((x + 10, 2), label, fill=tuple(int(c) for c in TYPE_COLOURS[0]))  # bitmap font: no new colours
        x += 14 + int(draw.textlength(label))
    return np.asarray(canvas, dtype=np.uint8)


@functools.lru_cache(maxsize=8)
def _background(params, pixels, margin):
    """Shore, water and goal disc: the same for every frame of a lake."""
    scale = pixels / (params.size + 2 * margin)
    image = np.empty((pixels, pixels, 3), dtype=np.uint8)
    image[:] = _SHORE
    rows, cols = np.mgrid[0:pixels, 0:pixels] + 0.5
    lake = margin * scale, (params.size + margin) * scale  # the lake spans [0, size] in both axes
    in_lake = (rows >= lake[0]) & (rows < lake[1]) & (cols >= lake[0]) & (cols < lake[1])
    image[in_lake] = _WATER
    goal_col = (params.goal[0] + margin) * scale
    goal_row = (params.size + margin - params.goal[1]) * scale
    image[in_lake & ((rows - goal_row) ** 2 + (cols - goal_col) ** 2 <= (params.goal_radius * scale) ** 2)] = _GOAL
    image.flags.writeable = False
    return image


def _disc(image, column, row, radius, colour):
    """Fill a disc, clipped to the picture (only its bounding box is touched)."""
    height, width = image.shape[:2]
    r0, r1 = max(int(row - radius), 0), min(int(row + radius) + 2, height)
    c0, c1 = max(int(column - radius), 0), min(int(column + radius) + 2, width)
    if r0 >= r1 or c0 >= c1:
        return
    rr, cc = np.mgrid[r0:r1, c0:c1] + 0.5
    mask = (rr - row) ** 2 + (cc - column) ** 2 <= radius**2
    image[r0:r1, c0:c1][mask] = colour


def _line(image, c0, r0, c1, r1, colour):
    """A one-pixel line by dense sampling, clipped to the picture."""
    n = int(max(abs(c1 - c0), abs(r1 - r0)) * 2) + 2
    t = np.linspace(0.0, 1.0, n)
    cc = np.round(c0 + t * (c1 - c0)).astype(np.int64)
    rr = np.round(r0 + t * (r1 - r0)).astype(np.int64)
    keep = (rr >= 0) & (rr < image.shape[0]) & (cc >= 0) & (cc < image.shape[1])
    image[rr[keep], cc[keep]] = colour


def save_gif(frames: Sequence[np.ndarray], path: StrPath, fps: float = 10) -> None:
    """Write RGB frames as an animated, looping GIF, atomically.

    Parameters
    ----------
    frames : sequence of uint8 arrays of shape (H, W, 3), all the same shape
    path : str or path-like, ending in ``.gif``
    fps : float, default 10

    Raises
    ------
    ValueError
        For no frames, frames of different or wrong shapes, or a path that does
        not end in ``.gif``.
    OSError
        When the file cannot be written.
    """
    path = os.fspath(path)
    if not path.lower().endswith(".gif"):
        raise ValueError(f"path must end with .gif, got {path!r}")
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not 0 < fps <= 100:
        raise ValueError(f"fps must be a number in (0, 100], got {fps!r}")
    frames = [np.asarray(frame) for frame in frames]
    if not frames:
        raise ValueError("frames must hold at least one frame, got 0")
    shape = frames[0].shape
    for i, frame in enumerate(frames):
        if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3 or frame.shape != shape:
            raise ValueError(
                f"frames must be uint8 arrays of one shape (H, W, 3); frame {i} has dtype {frame.dtype} "
                f"and shape {frame.shape}, frame 0 has shape {shape}"
            )
    images = _to_palette(frames)
    try:
        atomic_write(os.fspath(path), lambda handle: images[0].save(
            handle, format="GIF", save_all=True, append_images=images[1:], duration=int(round(1000 / fps)), loop=0))
    except OSError as error:
        raise OSError(f"cannot write {path}: {error.strerror or error}") from error


def _to_palette(frames):
    """Palette images for the GIF. Frames drawn by :func:`render_frame` hold
    only the module's few colours, which map straight to a fixed palette
    (cheaper than Pillow's own quantisation of every frame); any other frame is
    quantised by Pillow."""
    from PIL import Image

    colours = np.unique(np.concatenate([TYPE_COLOURS, [_WATER, _SHORE, _GOAL, _LINK, _WHITE]]), axis=0)
    keys = (colours[:, 0].astype(np.int64) << 16) | (colours[:, 1].astype(np.int64) << 8) | colours[:, 2]
    order = np.argsort(keys)
    keys, colours = keys[order], colours[order]
    palette = np.zeros((256, 3), dtype=np.uint8)
    palette[: len(colours)] = colours
    images = []
    for frame in frames:
        frame_keys = (frame[..., 0].astype(np.int64) << 16) | (frame[..., 1].astype(np.int64) << 8) | frame[..., 2]
        index = np.minimum(np.searchsorted(keys, frame_keys), len(keys) - 1)
        if np.array_equal(keys[index], frame_keys):
            image = Image.fromarray(index.astype(np.uint8), mode="P")
            image.putpalette(palette.ravel().tolist())
        else:
            image = Image.fromarray(frame).quantize(colors=256)
        images.append(image)
    return images
