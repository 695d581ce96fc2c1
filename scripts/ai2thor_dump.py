#!/usr/bin/env python3
"""Dump AI2-THOR scenes as essg layout JSON (the schema of the shared iTHOR kitchens).

For users who have AI2-THOR installed (`pip install ai2thor`, a display or CloudRendering):
it starts the simulator, and for every requested scene writes `OUT/NAME.json` with the
objects (boxes, parents, flags), the reachable grid, the default start pose, the scene
bounds, and the objects visible from the start (90 degree FOV, 1.5 m) as labels for
`essg-cache check-visibility`.

    python3 scripts/ai2thor_dump.py --out layouts/ --scenes FloorPlan201 FloorPlan301
    python3 scripts/ai2thor_dump.py --out layouts/ --procthor 10   # ProcTHOR-10k train houses

This script is not run by the tests (the simulator cannot run here); the schema it writes
is the one `Scene::load` reads and `essg-cache procgen` writes.
"""
import argparse
import json
import os
import sys


def box(b):
    return {"center": b["center"], "size": b["size"]}


def dump_scene(controller, name, grid):
    event = controller.last_event
    meta = event.metadata
    reach = controller.step(action="GetReachablePositions").metadata["actionReturn"] or []
    agent = meta["agent"]
    objects = []
    for o in meta["objects"]:
        objects.append({
            "objectId": o["objectId"],
            "objectType": o["objectType"],
            "name": o.get("name"),
            "position": o.get("position"),
            "rotation": o.get("rotation"),
            "aabb": box(o["axisAlignedBoundingBox"]),
            "parentReceptacles": o.get("parentReceptacles"),
            "receptacleObjectIds": o.get("receptacleObjectIds"),
            "pickupable": o.get("pickupable", False),
            "receptacle": o.get("receptacle", False),
            "openable": o.get("openable", False),
            "isOpen": o.get("isOpen", False),
            "moveable": o.get("moveable", False),
        })
    visible = [o["objectId"] for o in meta["objects"] if o.get("visible")]
    bounds = meta.get("sceneBounds") or {}
    return {
        "scene": name,
        "grid_size": grid,
        "sources": {"objects": "ai2thor_dump.py", "reachable": "GetReachablePositions"},
        "agent_start": {
            "x": agent["position"]["x"], "y": agent["position"]["y"], "z": agent["position"]["z"],
            "rotation": agent["rotation"]["y"], "horizon": agent.get("cameraHorizon", 0.0), "standing": True,
        },
        "scene_bounds": {"center": bounds.get("center"), "size": bounds.get("size")} if bounds else None,
        "reachable": [[p["x"], p["z"], "L"] for p in reach],
        "reachable_inside_v5_floor_object_aabb": [],
        "visible_at_start": {"fov90_dist1.5": visible},
        "alfred_openable_interaction_poses": [],
        "objects": objects,
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--scenes", nargs="*", default=[], help="iTHOR scene names, e.g. FloorPlan1")
    ap.add_argument("--procthor", type=int, default=0, help="number of ProcTHOR-10k train houses")
    ap.add_argument("--grid", type=float, default=0.25, help="reachable grid size in metres")
    args = ap.parse_args()
    try:
        from ai2thor.controller import Controller
    except ImportError:
        sys.exit("ai2thor is not installed: pip install ai2thor")
    os.makedirs(args.out, exist_ok=True)
    settings = dict(gridSize=args.grid, visibilityDistance=1.5, fieldOfView=90, renderDepthImage=False)
    jobs = [(s, s) for s in args.scenes]
    if args.procthor:
        import prior
        houses = prior.load_dataset("procthor-10k")["train"]
        jobs += [(f"ProcTHOR{i:05d}", houses[i]) for i in range(args.procthor)]
    controller = Controller(**settings)
    for name, scene in jobs:
        controller.reset(scene=scene, **settings)
        layout = dump_scene(controller, name, args.grid)
        path = os.path.join(args.out, f"{name}.json")
        with open(path, "w") as f:
            json.dump(layout, f)
        print(f"wrote {path}: {len(layout['objects'])} objects, {len(layout['reachable'])} reachable cells")
    controller.stop()


if __name__ == "__main__":
    main()
