"""How much of the table the overhead camera sees with the arm at the task's start joints and at the
robot calibration's perception pose, over start scenes of every task (synthetic images).

    python -m gsc.eval.perception_views [--scenes 40] [--pose X Y Z] [--calib PATH] [--camera PATH]

Prints, per object and in all, the fraction of objects seen each way, how many were rebuilt on the wrong
support or reported ambiguous, and the largest gap between a tag's PnP height and its true height
(what the support tolerance in gsc.perception.reconstruct rests on).
"""

from __future__ import annotations

import argparse
from collections import defaultdict

import numpy as np

from gsc.execution.commands import DEFAULT_CALIBRATION
from gsc.execution.safety import RobotCalibration
from gsc.perception.calibration import DEFAULT_CAMERA, DEFAULT_TAG_MAP, CameraCalibration, TagMap
from gsc.perception.detect import TagDetection, pnp_pose
from gsc.perception.reconstruct import observe
from gsc.perception.render import SyntheticCamera
from gsc.world.poses import Pose, top_down
from gsc.world.tasks import TASKS, sample_scene


def measure(n_scenes: int, perception_pose: Pose, camera: CameraCalibration, tags: TagMap) -> dict:
    """Counts per way of looking ("start", "perception"): seen and total per object, wrong supports,
    ambiguous ones, and the PnP height errors of the tags seen (m)."""
    names = list(TASKS)
    out = {way: {"seen": defaultdict(int), "total": defaultdict(int), "wrong_support": 0, "ambiguous": 0, "pnp": []}
           for way in ("start", "perception")}
    with SyntheticCamera(camera, tags) as cam:
        for k in range(n_scenes):
            task, seed = names[k % len(names)], k // len(names)
            scene = sample_scene(task, seed)
            for way, arm_at in (("start", None), ("perception", perception_pose)):
                image = cam.render(scene, arm_at=arm_at)
                obs = observe(image, camera, tags, scene)
                r = out[way]
                r["ambiguous"] += len(obs.ambiguous)
                for o in scene.objects:
                    r["total"][o.name] += 1
                    if o.name in obs.seen:
                        r["seen"][o.name] += 1
                        if abs(obs.scene.get(o.name).pose.position[2] - o.pose.position[2]) > 0.02:
                            r["wrong_support"] += 1
                        spec = tags.tags[obs.seen[o.name].tag]
                        s = obs.seen[o.name]
                        z = pnp_pose(camera, TagDetection(s.tag, s.pixels), spec.size).position[2]
                        r["pnp"].append(z - (o.pose * spec.offset).position[2])
    return out


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenes", type=int, default=40)
    p.add_argument("--pose", type=float, nargs=3, default=None, help="a perception tool position (pointing down) to try")
    p.add_argument("--calib", default=DEFAULT_CALIBRATION)
    p.add_argument("--camera", default=str(DEFAULT_CAMERA))
    args = p.parse_args(argv)
    pose = RobotCalibration.load(args.calib).perception_pose
    if args.pose is not None:
        pose = Pose.make(args.pose, top_down(0.0))
    out = measure(args.scenes, pose, CameraCalibration.load(args.camera), TagMap.load(DEFAULT_TAG_MAP))
    print(f"{args.scenes} start scenes over {len(TASKS)} tasks; perception pose: tool at {np.round(pose.position, 3).tolist()}")
    objects = sorted(out["start"]["total"])
    print(f"{'object':>11}  {'at start joints':>16}  {'at perception pose':>18}")
    for name in objects:
        cells = [f"{out[w]['seen'][name]}/{out[w]['total'][name]}" for w in ("start", "perception")]
        print(f"{name:>11}  {cells[0]:>16}  {cells[1]:>18}")
    for way in ("start", "perception"):
        r = out[way]
        seen, total = sum(r["seen"].values()), sum(r["total"].values())
        pnp = np.abs(r["pnp"])
        print(f"{way:>10}: {seen}/{total} objects seen ({seen / total:.1%}), {r['wrong_support']} on a wrong support, "
              f"{r['ambiguous']} ambiguous; |PnP height error| mean {pnp.mean() * 100:.1f} cm, max {pnp.max() * 100:.1f} cm")


if __name__ == "__main__":
    main()
