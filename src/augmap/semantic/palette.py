"""Class colours: one fixed qualitative palette for every picture and the web UI.

The palette (``class_palette.json`` in this package, also :func:`palette_json`) is a
Glasbey-style list: colours picked greedily from a regular sRGB grid so that each is as far as
possible in CIELAB from those before it and from the colours the maps already use (black
occupied, white and the greys of free and unknown cells, the keep-out magenta, the costmap
shades), and greys are left out. Common classes have fixed places in it; any other class gets
the first free colour after a place derived from its name, so one picture never shows two
classes in the same colour (up to the palette's size) and the same class keeps its colour from
picture to picture.

:func:`class_colours` is what a picture (or the browser, from the JSON) calls with the classes
it shows; :func:`class_colour` gives one class's colour when no other class competes.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable, Sequence
from functools import cache
from importlib import resources
from typing import Any

import numpy as np
import numpy.typing as npt

RGB = tuple[int, int, int]

MAP_COLOURS: tuple[RGB, ...] = (
    (0, 0, 0),  # occupied
    (255, 255, 255),
    (224, 224, 224),  # free
    (205, 205, 205),  # unknown
    (128, 128, 128),
    (200, 0, 200),  # keep-out tint
    (220, 0, 0),
)
"""Colours the map pictures already use; the palette keeps away from them."""

KNOWN_CLASSES: tuple[str, ...] = (
    "chair",
    "table",
    "desk",
    "cabinet",
    "bin",
    "box",
    "bag",
    "door",
    "person",
    "glass_partition",
    "bed",
    "night_stand",
    "sofa",
    "dresser",
    "lamp",
    "bookshelf",
    "monitor",
    "toilet",
    "bathtub",
    "sink",
    "counter",
    "shelf",
    "pillow",
    "tv",
)
"""Classes with a fixed place in the palette, in order (distinct colours among them)."""


def srgb_to_lab(rgb: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """(..., 3) sRGB 0..255 -> CIELAB (D65)."""
    c = np.asarray(rgb, dtype=np.float64) / 255.0
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    m = np.array(
        [
            [0.4124564, 0.3575761, 0.1804375],
            [0.2126729, 0.7151522, 0.0721750],
            [0.0193339, 0.1191920, 0.9503041],
        ]
    )
    xyz = lin @ m.T / np.array([0.95047, 1.0, 1.08883])
    d = 6.0 / 29.0
    f = np.where(xyz > d**3, np.cbrt(xyz), xyz / (3 * d * d) + 4.0 / 29.0)
    lab = np.empty_like(f)
    lab[..., 0] = 116.0 * f[..., 1] - 16.0
    lab[..., 1] = 500.0 * (f[..., 0] - f[..., 1])
    lab[..., 2] = 200.0 * (f[..., 1] - f[..., 2])
    return lab


def delta_e(a: npt.ArrayLike, b: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """CIE76 colour difference of sRGB colours (broadcasting); about 2.3 is just noticeable."""
    return np.asarray(np.linalg.norm(srgb_to_lab(a) - srgb_to_lab(b), axis=-1))


def generate_palette(
    n: int = 32, step: int = 15, min_chroma: float = 30.0, reserved: Sequence[RGB] = MAP_COLOURS
) -> list[RGB]:
    """The greedy max-min CIELAB palette (see the module docstring); deterministic."""
    g = np.arange(0, 256, step)
    cand = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)
    lab = srgb_to_lab(cand)
    chroma = np.hypot(lab[:, 1], lab[:, 2])
    keep = (chroma >= min_chroma) & (lab[:, 0] >= 30.0) & (lab[:, 0] <= 90.0)
    cand, lab = cand[keep], lab[keep]
    dmin = np.full(len(cand), np.inf)
    for r in reserved:
        dmin = np.minimum(dmin, np.linalg.norm(lab - srgb_to_lab(r), axis=1))
    out: list[RGB] = []
    for _ in range(n):
        i = int(np.argmax(dmin))
        out.append((int(cand[i, 0]), int(cand[i, 1]), int(cand[i, 2])))
        dmin = np.minimum(dmin, np.linalg.norm(lab - lab[i], axis=1))
    return out


def _hex(c: RGB) -> str:
    return "#{:02x}{:02x}{:02x}".format(*c)


def _unhex(s: str) -> RGB:
    return (int(s[1:3], 16), int(s[3:5], 16), int(s[5:7], 16))


def palette_document(n: int = 32) -> dict[str, Any]:
    """The content of ``class_palette.json``."""
    cols = generate_palette(n)
    return {
        "format": "augmap.class_palette/1",
        "description": (
            "Qualitative class colours (greedy max-min CIELAB, away from the map's greys). "
            "Known classes take their index; another class takes the first colour not used by "
            "the other classes of the picture, starting at its preferred index."
        ),
        "colours": [_hex(c) for c in cols],
        "classes": {name: i for i, name in enumerate(KNOWN_CLASSES)},
        "preferred_index": "int(md5(utf-8 name)[:8], 16) % len(colours)",
    }


@cache
def _doc() -> dict[str, Any]:
    text = resources.files("augmap.semantic").joinpath("class_palette.json").read_text("utf-8")
    doc: dict[str, Any] = json.loads(text)
    return doc


def palette_json() -> str:
    """``class_palette.json`` as text (what the web UI loads)."""
    return json.dumps(_doc(), indent=1) + "\n"


def palette() -> list[RGB]:
    """The palette's colours, in order."""
    return [_unhex(s) for s in _doc()["colours"]]


def preferred_index(name: str) -> int:
    """A class's place in the palette when no other class takes it."""
    known: dict[str, int] = _doc()["classes"]
    n = len(_doc()["colours"])
    if name in known:
        return int(known[name]) % n
    return int(hashlib.md5(name.encode("utf-8")).hexdigest()[:8], 16) % n


def class_colours(names: Iterable[str]) -> dict[str, RGB]:
    """Distinct colours for the classes shown together (stable for the same set).

    Known classes are placed first (in :data:`KNOWN_CLASSES` order), then the others by name;
    each takes its preferred colour unless an earlier one has it, then the next free one. With
    more classes than colours, colours repeat.
    """
    cols = palette()
    n = len(cols)
    order = _doc()["classes"]
    uniq = sorted(set(names), key=lambda s: (order.get(s, len(order)), s))
    taken: set[int] = set()
    out: dict[str, RGB] = {}
    for name in uniq:
        i = preferred_index(name)
        if len(taken) < n:
            while i in taken:
                i = (i + 1) % n
        taken.add(i)
        out[name] = cols[i]
    return out


def class_colour(name: str) -> RGB:
    """One class's colour (its preferred place)."""
    return palette()[preferred_index(name)]
