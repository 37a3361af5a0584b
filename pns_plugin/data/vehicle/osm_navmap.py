"""Argoverse 1 OpenStreetMap road graphs (MIA, PIT): **road centre lines, not lanes**, cut around a target.

**Files.** ``<data_root>/argoverse1_navmap_osm/<CITY>.json`` (``MIA.json``, ``PIT.json``), networkx
node-link/adjacency JSON in the Argoverse 1 city frame (metres): ``{"directed": true, "nodes": [{"id",
"x", "y"}, …], "adjacency": [[{"id": successor}, …], …]}`` — ``adjacency[i]`` lists the successors of
``nodes[i]`` and each (node → successor) pair is one straight, directed road segment (Schmidt et al.,
ICRA 2023; OSM data © OpenStreetMap contributors, ODbL; the maps CC BY-NC 4.0).

**What it is.** One polyline per *road*, not per lane: multi-lane roads are a single line, two-way
roads are two opposite directed edges on the same geometry, there are no lane widths, lane types,
intersections or traffic controls. It stands in for LAformer's lane input only as a coarse road
prior; call it "road map" / "road centre lines", never "HD map" or "lanes".

**Spatial index.** :class:`RoadGraph` buckets every edge into the square grid cells (``cell`` = 50 m)
its bounding box overlaps, once per city and process (:func:`load_road_graph` caches by file path,
size and mtime). :meth:`RoadGraph.edges_near` reads only the cells a query circle overlaps and keeps
the edges whose segment comes within the radius (exact point–segment distance), so cutting a sample
costs the few dozen edges around it, not the city's 6,544 (MIA) / 16,093 (PIT).

**Into LAformer's lane format** (:meth:`RoadGraph.polylines_near`, then
:func:`~pns_plugin.data.vehicle.build_sample`): the directed edges within ``radius`` of the target's
current position — by default the farthest corner of the extent box, 94.3 m for LAformer's
``x ∈ [-50, 50], y ∈ [-20, 80]`` — each as a 2-point polyline, are moved to the target frame,
resampled at 1 m, clipped to the extent box and cut into chunks of ``P = 10`` points (~9 m;
consecutive chunks share their end point). Both directions of a two-way road are kept (the point
order carries the direction). Attributes (:data:`~pns_plugin.data.vehicle.LANE_ATTRS`) are all 0:
unknown intersection and traffic control, and a straight edge never turns.

**Bad input** (:func:`read_road_graph`, a :class:`~pns_plugin.data.errors.DataFormatError` naming the
file and the field): invalid JSON (line, column), a missing ``nodes`` / ``adjacency`` key,
``adjacency`` and ``nodes`` of different lengths, a node without a finite ``x``/``y`` within
:data:`~pns_plugin.data.vehicle.MAX_ABS_COORDINATE`, a duplicated node id (or an integer id beyond 64 bits),
a successor id that is no node, an edge longer than :data:`~pns_plugin.data.vehicle.sample.MAX_POLYLINE_LENGTH`
(the spatial index would cover millions of cells).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pns_plugin.core.errors import InputError
from pns_plugin.data.errors import DataFormatError, DataRootError
from pns_plugin.data.roots import resolve_data_root
from pns_plugin.data.vehicle.sample import LANE_ATTRS, MAX_ABS_COORDINATE, MAX_POLYLINE_LENGTH, Extent

__all__ = ["NAVMAP_DIR", "CITIES", "RoadGraph", "read_road_graph", "load_road_graph", "navmap_dir",
           "extent_radius", "city_graph_path"]

#: Folder of the road graphs inside the data root.
NAVMAP_DIR = "argoverse1_navmap_osm"
#: The Argoverse 1 cities (``CITY_NAME`` values) and their files.
CITIES = ("MIA", "PIT")
#: Grid cell of the spatial index (metres).
DEFAULT_CELL = 50.0


def extent_radius(extent: Extent | None, default: float = 100.0) -> float:
    """Distance from the target (the origin) to the farthest corner of ``extent`` (``default`` if ``None``)."""
    if extent is None:
        return float(default)
    return max(math.hypot(x, y) for x in (extent.x_min, extent.x_max) for y in (extent.y_min, extent.y_max))


@dataclass
class RoadGraph:
    """A city's directed road graph with a grid index over its edges.

    Attributes:
        path: the JSON file; ``city``: its name (the file stem).
        node_ids: ``[N]`` int64 ids; ``nodes``: ``[N, 2]`` float64 city-frame positions (m).
        edges: ``[E, 2]`` int64 rows of ``nodes`` (from, to), in file order.
        cell: grid cell size (m).
    """

    path: str
    city: str
    node_ids: np.ndarray
    nodes: np.ndarray
    edges: np.ndarray
    cell: float = DEFAULT_CELL
    _grid: dict[tuple[int, int], np.ndarray] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        self.build_index(self.cell)

    @property
    def num_edges(self) -> int:
        return len(self.edges)

    @property
    def segments(self) -> np.ndarray:
        """``[E, 2, 2]`` start and end point of every edge."""
        return self.nodes[self.edges]

    def build_index(self, cell: float = DEFAULT_CELL) -> None:
        """(Re)build the grid: cell ``(i, j)`` → ``[k]`` edges whose bounding box overlaps it."""
        if not cell > 0:
            raise InputError(f"cell must be > 0, got {cell}")
        self.cell = float(cell)
        seg = self.segments
        lo = np.floor(seg.min(axis=1) / self.cell).astype(np.int64)  # [E, 2]
        hi = np.floor(seg.max(axis=1) / self.cell).astype(np.int64)
        buckets: dict[tuple[int, int], list[int]] = {}
        for e in range(len(seg)):
            for i in range(lo[e, 0], hi[e, 0] + 1):
                for j in range(lo[e, 1], hi[e, 1] + 1):
                    buckets.setdefault((i, j), []).append(e)
        self._grid = {k: np.asarray(v, dtype=np.int64) for k, v in buckets.items()}

    def edges_near(self, center: np.ndarray, radius: float) -> np.ndarray:
        """``[k]`` sorted edge indices whose segment comes within ``radius`` m of ``center`` ``[2]``."""
        cx, cy = (float(v) for v in np.asarray(center, dtype=np.float64).reshape(2))
        r = float(radius)
        i0, i1 = math.floor((cx - r) / self.cell), math.floor((cx + r) / self.cell)
        j0, j1 = math.floor((cy - r) / self.cell), math.floor((cy + r) / self.cell)
        found = [self._grid[(i, j)] for i in range(i0, i1 + 1) for j in range(j0, j1 + 1) if (i, j) in self._grid]
        if not found:
            return np.zeros(0, dtype=np.int64)
        cand = np.unique(np.concatenate(found))
        a, b = self.nodes[self.edges[cand, 0]], self.nodes[self.edges[cand, 1]]
        d = b - a
        length2 = np.einsum("ij,ij->i", d, d)
        p = np.array([cx, cy])
        t = np.clip(np.einsum("ij,ij->i", p - a, d) / np.where(length2 > 0, length2, 1.0), 0.0, 1.0)
        dist = np.hypot(*(a + t[:, None] * d - p).T)
        return cand[dist <= r]

    def polylines_near(self, center: np.ndarray, radius: float) -> tuple[list[np.ndarray], np.ndarray]:
        """``(polylines, attrs)``: the edges near ``center`` as ``[2, 2]`` global polylines (road centre
        lines, directed) and their ``[k, 3]`` all-zero :data:`~pns_plugin.data.vehicle.LANE_ATTRS`."""
        idx = self.edges_near(center, radius)
        seg = self.nodes[self.edges[idx]]
        return list(seg), np.zeros((len(idx), len(LANE_ATTRS)), dtype=np.float32)


def _number(path: str, value, fieldname: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise DataFormatError(path, f"{value!r} is not a number; expected metres", field=fieldname)
    value = float(value)
    if not math.isfinite(value) or abs(value) > MAX_ABS_COORDINATE:
        raise DataFormatError(path, f"{value!r}; expected finite metres within {MAX_ABS_COORDINATE:g}", field=fieldname)
    return value


def read_road_graph(path: str | os.PathLike, cell: float = DEFAULT_CELL) -> RoadGraph:
    """Parse and validate one road-graph JSON (rules in the module docstring) and index it."""
    path = os.fspath(path)
    try:
        with open(path, encoding="utf-8") as fh:
            obj = json.load(fh)
    except json.JSONDecodeError as exc:
        raise DataFormatError(path, f"invalid JSON: {exc.msg}", line=exc.lineno, column=exc.colno) from None
    except UnicodeDecodeError as exc:
        raise DataFormatError(path, f"not UTF-8 text ({exc})") from None
    if not isinstance(obj, dict):
        raise DataFormatError(path, f"the JSON holds a {type(obj).__name__}; expected a networkx adjacency object")
    for key in ("nodes", "adjacency"):
        if key not in obj:
            raise DataFormatError(path, f"missing key {key!r}; expected networkx adjacency JSON "
                                  "{directed, nodes: [{id, x, y}], adjacency: [[{id}]]}", field=key)
        if not isinstance(obj[key], list):
            raise DataFormatError(path, f"is a {type(obj[key]).__name__}; expected a list", field=key)
    nodes, adjacency = obj["nodes"], obj["adjacency"]
    if len(adjacency) != len(nodes):
        raise DataFormatError(path, f"{len(adjacency)} adjacency lists for {len(nodes)} nodes; expected one per node",
                              field="adjacency")
    ids = np.zeros(len(nodes), dtype=np.int64)
    xy = np.zeros((len(nodes), 2))
    row_of: dict = {}
    for i, node in enumerate(nodes):
        if not isinstance(node, dict) or "id" not in node:
            raise DataFormatError(path, f"{node!r}; expected an object with id, x, y", field=f"nodes[{i}]")
        nid = node["id"]
        if isinstance(nid, bool) or not isinstance(nid, (int, str)) or (isinstance(nid, int) and
                                                                       not -2**63 <= nid < 2**63):
            raise DataFormatError(path, f"node id {nid!r}; expected an integer (64-bit) or a string",
                                  field=f"nodes[{i}].id")
        if nid in row_of:
            raise DataFormatError(path, f"node id {nid!r} also at nodes[{row_of[nid]}]; expected unique ids",
                                  field=f"nodes[{i}].id")
        row_of[nid] = i
        ids[i] = nid if isinstance(nid, int) else i
        for c, key in enumerate("xy"):
            if key not in node:
                raise DataFormatError(path, f"missing key {key!r}", field=f"nodes[{i}].{key}")
            xy[i, c] = _number(path, node[key], f"nodes[{i}].{key}")
    edges, where = [], []
    for i, succ in enumerate(adjacency):
        if not isinstance(succ, list):
            raise DataFormatError(path, f"is a {type(succ).__name__}; expected a list of {{id}}",
                                  field=f"adjacency[{i}]")
        for j, item in enumerate(succ):
            nid = item.get("id") if isinstance(item, dict) else None
            if not isinstance(nid, (int, str)) or isinstance(nid, bool) or nid not in row_of:
                raise DataFormatError(path, f"successor {item!r} is not a node id", field=f"adjacency[{i}][{j}].id")
            edges.append((i, row_of[nid]))
            where.append((i, j))
    edge_arr = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    lengths = np.hypot(*(xy[edge_arr[:, 1]] - xy[edge_arr[:, 0]]).T)  # coordinates are bounded: no overflow
    if (lengths > MAX_POLYLINE_LENGTH).any():
        e = int(np.flatnonzero(lengths > MAX_POLYLINE_LENGTH)[0])
        i, j = where[e]
        raise DataFormatError(path, f"the edge from nodes[{i}] to nodes[{edge_arr[e, 1]}] is {lengths[e]:.4g} m long; "
                              f"expected at most {MAX_POLYLINE_LENGTH:g} m (a corrupt node?)",
                              field=f"adjacency[{i}][{j}]")
    return RoadGraph(path, Path(path).stem, ids, xy, edge_arr, cell)


_GRAPHS: dict[tuple[str, int, int, float], RoadGraph] = {}


def load_road_graph(path: str | os.PathLike, cell: float = DEFAULT_CELL) -> RoadGraph:
    """:func:`read_road_graph`, cached per process by (real path, size, mtime, cell): one index per city."""
    real = os.path.realpath(path)
    st = os.stat(real)
    key = (real, st.st_size, st.st_mtime_ns, float(cell))
    if key not in _GRAPHS:
        _GRAPHS[key] = read_road_graph(path, cell)
    return _GRAPHS[key]


def navmap_dir(data_root: str | os.PathLike | None = None) -> Path:
    """``<data_root>/argoverse1_navmap_osm`` (or ``data_root`` itself when it holds ``MIA.json``/``PIT.json``)."""
    root = resolve_data_root(data_root)
    for cand in (root / NAVMAP_DIR, root):
        if cand.is_dir() and any((cand / f"{c}.json").is_file() for c in CITIES):
            return cand
    raise DataRootError(f"no Argoverse 1 road graphs under {root}: expected {root / NAVMAP_DIR}/MIA.json and "
                        "PIT.json (the OpenStreetMap navigation maps of schmidt-ju/argoverse-navmap)")


def city_graph_path(folder: str | os.PathLike, city: str) -> Path:
    """The JSON of ``city`` in ``folder``; a missing one is a ``DataRootError`` naming it."""
    path = Path(folder) / f"{city}.json"
    if not path.is_file():
        raise DataRootError(f"road graph {path} not found for city {city!r}: expected one JSON per city "
                            f"({', '.join(CITIES)}) in {folder}")
    return path
