"""Builder of a tiny nuScenes-format dataset (tables + map expansion + prediction scenes) for tests.

Layout written under ``root``::

    root/v1.0-mini/{category,attribute,visibility,instance,sensor,calibrated_sensor,ego_pose,log,
                    scene,sample,sample_data,sample_annotation,map}.json
    root/maps/fixture_mask.png                       # 1x1 map mask the map table points at
    root/maps/expansion/boston-seaport.json          # minimal map expansion (v1.3) NuScenesMap loads
    root/maps/prediction/prediction_scenes.json

Two scenes of 20 keyframes at 2 Hz in ``boston-seaport``, named from the devkit's hard-coded mini
splits: ``scene-0061`` (``mini_train``) and ``scene-0103`` (``mini_val``). Agents (all synthetic):

scene-0061
    ``carW`` car driving towards −x at 5 m/s on ``y = 100``, yaw alternating ``π − 0.02`` /
    ``−π + 0.02`` (the circular-mean case); ``carN`` car driving +y; ``ped`` pedestrian; ``bike``
    bicycle; ``barrier`` (``movable_object``, never a neighbour); ``far`` car 800 m away (outside the
    extent); ``late`` car first seen at keyframe 10; ``gappy`` truck missing keyframe 6.
scene-0103
    ``carE`` car driving +x at 6 m/s on the lane; ``ped2`` pedestrian; ``carT`` car approaching the
    intersection at 5 m/s (its lanes include the turning connector and the stop line).

Map: lane ``laneA`` straight along +x on ``y = 100`` from ``x = 150`` to ``350`` (not an intersection,
crosses a stop line at ``x ∈ [345, 349]``) and lane connector ``laneB``, a 90° left turn of radius
10 m from ``(350, 100)`` to ``(360, 110)`` inside an intersection road segment.

:data:`EXPECTED` lists the challenge tokens and how many of them the loader must skip.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

__all__ = ["build_nuscenes_fixture", "token", "EXPECTED", "LOCATION"]

LOCATION = "boston-seaport"
T0 = 1_533_151_603_547_590  # microseconds
STEP_US = 500_000
N_SAMPLES = 20
HALF_PI = math.pi / 2


def token(name: str) -> str:
    """Deterministic 32-hex token (no underscore, like the real ones)."""
    return hashlib.md5(name.encode()).hexdigest()


def _quat(yaw: float) -> list[float]:
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


def _agents():
    """name → (category, scene, {keyframe: (x, y, yaw)})."""
    a = {}
    k_all = range(N_SAMPLES)
    a["carW"] = (
        "vehicle.car",
        "A",
        {k: (300.0 - 2.5 * k, 100.0, (math.pi - 0.02) if k % 2 == 0 else (-math.pi + 0.02)) for k in k_all},
    )
    a["carN"] = ("vehicle.car", "A", {k: (290.0, 80.0 + 2.0 * k, HALF_PI) for k in k_all})
    a["ped"] = ("human.pedestrian.adult", "A", {k: (275.0, 95.0 + 0.7 * k, HALF_PI) for k in k_all})
    a["bike"] = ("vehicle.bicycle", "A", {k: (270.0 + 1.5 * k, 104.0, 0.0) for k in k_all})
    a["barrier"] = ("movable_object.barrier", "A", {k: (285.0, 102.0, 0.0) for k in k_all})
    a["far"] = ("vehicle.car", "A", {k: (900.0 + k, 900.0, 0.0) for k in k_all})
    a["late"] = ("vehicle.car", "A", {k: (250.0 + 3.0 * (k - 10), 98.0, 0.0) for k in range(10, N_SAMPLES)})
    a["gappy"] = ("vehicle.truck", "A", {k: (260.0, 90.0 + 1.0 * k, HALF_PI) for k in k_all if k != 6})
    a["carE"] = ("vehicle.car", "B", {k: (160.0 + 3.0 * k, 100.0, 0.0) for k in k_all})
    a["ped2"] = ("human.pedestrian.adult", "B", {k: (190.0, 110.0 - 0.5 * k, -HALF_PI) for k in k_all})
    a["carT"] = ("vehicle.car", "B", {k: (300.0 + 2.5 * k, 100.0, 0.0) for k in range(16)})
    return a


SCENES = {"A": "scene-0061", "B": "scene-0103"}

#: Challenge tokens per split: (agent, keyframe). ``skipped`` = how many have no past record.
EXPECTED = {
    "mini_train": {
        "targets": [
            ("carW", 1),
            ("carW", 4),
            ("carW", 8),
            ("carW", 12),
            ("carW", 15),
            ("carN", 6),
            ("late", 10),
            ("late", 12),
        ],
        "skipped": 1,  # late@10: first annotation of its instance
    },
    "mini_val": {
        "targets": [("carE", 0), ("carE", 5), ("carE", 10), ("carT", 8)],
        "skipped": 1,  # carE@0: first keyframe of the scene
    },
}


def _sample_token(scene: str, k: int) -> str:
    return token(f"sample-{scene}-{k}")


def _ann_token(agent: str, k: int) -> str:
    return token(f"ann-{agent}-{k}")


def _tables() -> dict[str, list[dict]]:
    agents = _agents()
    cats = sorted({c for c, _, _ in agents.values()})
    t = {
        name: []
        for name in (
            "category",
            "attribute",
            "visibility",
            "instance",
            "sensor",
            "calibrated_sensor",
            "ego_pose",
            "log",
            "scene",
            "sample",
            "sample_data",
            "sample_annotation",
            "map",
        )
    }
    t["category"] = [{"token": token("cat-" + c), "name": c, "description": c} for c in cats]
    t["attribute"] = [{"token": token("attr-moving"), "name": "vehicle.moving", "description": "moving"}]
    t["visibility"] = [{"token": "4", "level": "v80-100", "description": "visible"}]
    t["sensor"] = [{"token": token("sensor-lidar"), "channel": "LIDAR_TOP", "modality": "lidar"}]
    t["calibrated_sensor"] = [
        {
            "token": token("calib"),
            "sensor_token": token("sensor-lidar"),
            "translation": [0.0, 0.0, 1.8],
            "rotation": [1.0, 0.0, 0.0, 0.0],
            "camera_intrinsic": [],
        }
    ]
    log_tokens = []
    for key, name in SCENES.items():
        log_tok = token("log-" + key)
        log_tokens.append(log_tok)
        t["log"].append(
            {
                "token": log_tok,
                "logfile": f"fixture-log-{key}",
                "vehicle": "fixture",
                "date_captured": "2018-08-01",
                "location": LOCATION,
            }
        )
        scene_tok = token("scene-" + key)
        t["scene"].append(
            {
                "token": scene_tok,
                "log_token": log_tok,
                "nbr_samples": N_SAMPLES,
                "name": name,
                "first_sample_token": _sample_token(key, 0),
                "last_sample_token": _sample_token(key, N_SAMPLES - 1),
                "description": "synthetic fixture scene",
            }
        )
        for k in range(N_SAMPLES):
            st = _sample_token(key, k)
            ts = T0 + (0 if key == "A" else 100_000_000) + k * STEP_US
            t["sample"].append(
                {
                    "token": st,
                    "timestamp": ts,
                    "scene_token": scene_tok,
                    "prev": _sample_token(key, k - 1) if k > 0 else "",
                    "next": _sample_token(key, k + 1) if k < N_SAMPLES - 1 else "",
                }
            )
            ego = token(f"ego-{key}-{k}")
            t["ego_pose"].append(
                {
                    "token": ego,
                    "timestamp": ts,
                    "rotation": [1.0, 0.0, 0.0, 0.0],
                    "translation": [200.0, 90.0, 0.0],
                }
            )
            sd = token(f"sd-{key}-{k}")
            t["sample_data"].append(
                {
                    "token": sd,
                    "sample_token": st,
                    "ego_pose_token": ego,
                    "calibrated_sensor_token": token("calib"),
                    "timestamp": ts,
                    "fileformat": "pcd",
                    "is_key_frame": True,
                    "height": 0,
                    "width": 0,
                    "filename": f"samples/LIDAR_TOP/fixture-{key}-{k}.pcd.bin",
                    "prev": token(f"sd-{key}-{k - 1}") if k > 0 else "",
                    "next": token(f"sd-{key}-{k + 1}") if k < N_SAMPLES - 1 else "",
                }
            )
    t["map"] = [
        {
            "token": token("map-" + LOCATION),
            "log_tokens": log_tokens,
            "category": "semantic_prior",
            "filename": "maps/fixture_mask.png",
        }
    ]
    for name, (cat, scene, track) in agents.items():
        ks = sorted(track)
        inst = token("inst-" + name)
        t["instance"].append(
            {
                "token": inst,
                "category_token": token("cat-" + cat),
                "nbr_annotations": len(ks),
                "first_annotation_token": _ann_token(name, ks[0]),
                "last_annotation_token": _ann_token(name, ks[-1]),
            }
        )
        for i, k in enumerate(ks):
            x, y, yaw = track[k]
            t["sample_annotation"].append(
                {
                    "token": _ann_token(name, k),
                    "sample_token": _sample_token(scene, k),
                    "instance_token": inst,
                    "visibility_token": "4",
                    "attribute_tokens": [],
                    "translation": [x, y, 1.0],
                    "size": [0.7, 0.7, 1.8] if cat.startswith("human") else [1.9, 4.5, 1.6],
                    "rotation": _quat(yaw),
                    "prev": _ann_token(name, ks[i - 1]) if i > 0 else "",
                    "next": _ann_token(name, ks[i + 1]) if i < len(ks) - 1 else "",
                    "num_lidar_pts": 10,
                    "num_radar_pts": 0,
                }
            )
    return t


def _map_expansion() -> dict:
    nodes, polygons = [], []

    def poly(name: str, corners: list[tuple[float, float]]) -> str:
        toks = []
        for i, (x, y) in enumerate(corners):
            nt = token(f"node-{name}-{i}")
            nodes.append({"token": nt, "x": x, "y": y})
            toks.append(nt)
        pt = token("poly-" + name)
        polygons.append({"token": pt, "exterior_node_tokens": toks, "holes": []})
        return pt

    def rect(name, x0, y0, x1, y1):
        return poly(name, [(x0, y0), (x1, y0), (x1, y1), (x0, y1)])

    lane_a, lane_b = token("laneA"), token("laneB")
    road_plain, road_int = token("road-plain"), token("road-int")
    drivable = token("drivable")
    return {
        "version": "1.3",
        "canvas_edge": [3000.0, 2200.0],
        "node": nodes,
        "line": [],
        "polygon": polygons,
        "drivable_area": [{"token": drivable, "polygon_tokens": [rect("drivable", 140, 85, 370, 120)]}],
        "road_segment": [
            {
                "token": road_plain,
                "polygon_token": rect("road-plain", 150, 95, 350, 105),
                "is_intersection": False,
                "drivable_area_token": drivable,
            },
            {
                "token": road_int,
                "polygon_token": rect("road-int", 350, 90, 365, 115),
                "is_intersection": True,
                "drivable_area_token": drivable,
            },
        ],
        "road_block": [],
        "lane": [
            {
                "token": lane_a,
                "polygon_token": rect("laneA", 150, 98, 350, 102),
                "lane_type": "CAR",
                "from_edge_line_token": None,
                "to_edge_line_token": None,
                "left_lane_divider_segments": [],
                "right_lane_divider_segments": [],
            }
        ],
        "ped_crossing": [],
        "walkway": [],
        "stop_line": [
            {
                "token": token("stop"),
                "polygon_token": rect("stop", 345, 97, 349, 103),
                "stop_line_type": "STOP_SIGN",
                "ped_crossing_tokens": [],
                "traffic_light_tokens": [],
                "road_block_token": "",
            }
        ],
        "carpark_area": [],
        "road_divider": [],
        "lane_divider": [],
        "traffic_light": [],
        "lane_connector": [{"token": lane_b, "polygon_token": rect("laneB", 348, 96, 364, 112)}],
        "arcline_path_3": {
            lane_a: [
                {
                    "start_pose": [150.0, 100.0, 0.0],
                    "end_pose": [350.0, 100.0, 0.0],
                    "shape": "LSL",
                    "radius": 999.0,
                    "segment_length": [0.0, 200.0, 0.0],
                }
            ],
            lane_b: [
                {
                    "start_pose": [350.0, 100.0, 0.0],
                    "end_pose": [360.0, 110.0, HALF_PI],
                    "shape": "LSL",
                    "radius": 10.0,
                    "segment_length": [10.0 * HALF_PI, 0.0, 0.0],
                }
            ],
        },
        "connectivity": {
            lane_a: {"incoming": [], "outgoing": [lane_b]},
            lane_b: {"incoming": [lane_a], "outgoing": []},
        },
    }


def build_nuscenes_fixture(root: str | Path, version: str = "v1.0-mini") -> Path:
    """Write the fixture under ``root`` and return ``root``."""
    root = Path(root)
    (root / version).mkdir(parents=True, exist_ok=True)
    for name, rows in _tables().items():
        (root / version / f"{name}.json").write_text(json.dumps(rows))
    (root / "maps" / "expansion").mkdir(parents=True, exist_ok=True)
    (root / "maps" / "prediction").mkdir(parents=True, exist_ok=True)
    from PIL import Image

    Image.new("L", (1, 1), 255).save(root / "maps" / "fixture_mask.png")
    (root / "maps" / "expansion" / f"{LOCATION}.json").write_text(json.dumps(_map_expansion()))
    scenes = {SCENES["A"]: [], SCENES["B"]: []}
    agents = _agents()
    for split in EXPECTED.values():
        for name, k in split["targets"]:
            scene = agents[name][1]
            scenes[SCENES[scene]].append(f"{token('inst-' + name)}_{_sample_token(scene, k)}")
    (root / "maps" / "prediction" / "prediction_scenes.json").write_text(json.dumps(scenes))
    return root
