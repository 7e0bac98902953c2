"""The live session: every map layer on one grid, the merge, the costmap, events and storage.

- :mod:`augmap.session.core`: :class:`Session` (layers, updates, incremental recompute);
- :mod:`augmap.session.events`: :class:`ChangeEvent` and the version/event stream;
- :mod:`augmap.session.store`: the SQLite database of a session, its checks and repair;
- :mod:`augmap.session.settings`: what a session accepts (grid bounds, stored settings).

Layers move onto another grid with :mod:`augmap.grid.resample`.
"""

from augmap.merge.objects import ObjectFootprint
from augmap.session.core import Session
from augmap.session.events import LAYERS, ChangeEvent, EditChanges
from augmap.session.settings import check_spec

# the public names are documented (and pickled) under the package, as before it was split
Session.__module__ = __name__
ChangeEvent.__module__ = __name__

__all__ = [
    "LAYERS",
    "ChangeEvent",
    "EditChanges",
    "ObjectFootprint",
    "Session",
    "check_spec",
]
