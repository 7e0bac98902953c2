"""The class palette: fixed, distinguishable, away from the map's greys, the same everywhere."""

from __future__ import annotations

import json
import random

import numpy as np

from augmap.semantic.palette import (
    KNOWN_CLASSES,
    MAP_COLOURS,
    class_colour,
    class_colours,
    delta_e,
    palette,
    palette_document,
    palette_json,
)

# CIE76 distance below which two flat patches read as "the same colour" next to each other
# (about 10 just-noticeable differences)
MIN_DELTA_E = 25.0


def test_the_shipped_json_is_what_the_generator_makes() -> None:
    doc = json.loads(palette_json())
    assert doc == palette_document(len(doc["colours"]))
    assert len(set(doc["colours"])) == len(doc["colours"]) >= len(KNOWN_CLASSES)


def test_palette_colours_are_far_apart_and_far_from_the_map_colours() -> None:
    cols = np.asarray(palette())
    d = delta_e(cols[:, None], cols[None])
    np.fill_diagonal(d, np.inf)
    assert d.min() >= MIN_DELTA_E
    assert delta_e(cols[:, None], np.asarray(MAP_COLOURS)[None]).min() >= MIN_DELTA_E
    # and a real check of the metric: two greys 19 levels apart are under the threshold
    assert delta_e((205, 205, 205), (224, 224, 224)) < MIN_DELTA_E


def test_no_two_classes_in_one_picture_look_alike() -> None:
    """Any set of classes up to the palette's size gets pairwise distinct colours, known or not,
    and a class keeps its colour when it is shown alone."""
    rng = random.Random(5)
    pool = [*KNOWN_CLASSES, "lamp", "plant", "sofa", "whiteboard", "printer", "fridge"]
    pool += [f"thing_{i}" for i in range(40)]
    pool = sorted(set(pool))
    n = len(palette())
    for _ in range(200):
        names = rng.sample(pool, rng.randint(2, n))
        cols = class_colours(names)
        assert set(cols) == set(names)
        c = np.asarray([cols[k] for k in names])
        d = delta_e(c[:, None], c[None])
        i, j = np.triu_indices(len(names), 1)
        worst = int(np.argmin(d[i, j]))
        assert d[i, j][worst] >= MIN_DELTA_E, (names[i[worst]], names[j[worst]])
    every_known = class_colours(KNOWN_CLASSES)
    assert len(set(every_known.values())) == len(KNOWN_CLASSES)
    assert class_colours(["bed", "night_stand"])["bed"] == class_colour("bed")
    assert class_colours(["sofa", "chair"]) == class_colours(["chair", "sofa"])
