"""`gsc perceive`: the scene in the cameras' images, as JSON.

    gsc perceive --image PATH [--image PATH ...] --calib PATH [--tags PATH] [--expect NAME,... | --session PATH] [--json PATH]

`--image` also takes `opencv:N` or `realsense` to grab a frame from a camera. A calibration file that
lists several cameras takes one `--image` for each, in its order, and their views are fused. With `--expect` or
`--session` the named objects (or the session's) must all be seen: the exit status is 1 and the
missing ones are named when they are not; so is an object whose support (table or rack) cannot be told.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path

from gsc.perception.calibration import DEFAULT_CAMERA, DEFAULT_TAG_MAP


@dataclass(frozen=True)
class PerceiveConfig:
    images: tuple[str, ...]  # one image source per camera of `calib`
    calib: str = str(DEFAULT_CAMERA)
    tags: str = str(DEFAULT_TAG_MAP)
    expect: tuple[str, ...] = ()
    session: str | None = None
    json: str | None = None


def run_perceive(config: PerceiveConfig, echo=print) -> int:
    from gsc.perception.sources import open_perceiver

    expected = None
    if config.session:
        from gsc.session import load

        expected = load(config.session).scene
    perceiver = open_perceiver(config.images, config.calib, config.tags)
    try:
        obs = perceiver.observe(expected)
    finally:
        perceiver.close()
    for name in config.expect:
        if name not in obs.seen:
            obs.missing[name] = "its tag is not in the image" if perceiver.tags.of(name) else "it has no tag in the tag map"
    report = obs.to_json()
    text = json.dumps(report, indent=1)
    if config.json:
        Path(config.json).parent.mkdir(parents=True, exist_ok=True)
        Path(config.json).write_text(text + "\n")
    for name, s in obs.seen.items():
        x, y, z = s.pose.position
        echo(f"{name:>11}: tag {s.tag} ({s.camera}), x {x:+.3f} y {y:+.3f} z {z:.3f} m, yaw {s.pose.yaw:+.3f} rad, on the {s.support}")
    for name, why in report["missing"].items():
        echo(f"{name:>11}: NOT SEEN ({why})")
    for name, why in obs.ambiguous.items():
        echo(f"{name:>11}: SUPPORT UNKNOWN ({why})")
    for name, how in obs.assumed.items():
        echo(f"{name:>11}: assumed: {how}")
    for name, how in obs.disagreements.items():
        echo(f"{name:>11}: views disagree: {how}")
    for problem in obs.problems:
        echo(f"warning: {problem}")
    if obs.unknown:
        echo(f"tags not in the tag map: {obs.unknown}")
    if not config.json:
        echo(text)
    return 1 if obs.missing or obs.ambiguous else 0


def _perceive(args: argparse.Namespace) -> int:
    expect = tuple(n.strip() for n in args.expect.split(",") if n.strip()) if args.expect else ()
    return run_perceive(PerceiveConfig(tuple(args.image), args.calib, args.tags, expect, args.session, args.json))


def add_perceive(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("perceive", help="AprilTags in camera images -> the scene (real to sim)")
    p.add_argument("--image", required=True, action="append",
                   help="an image file, opencv:N (camera N) or realsense; once per camera of --calib, in its order")
    p.add_argument("--calib", default=str(DEFAULT_CAMERA), help="camera calibration JSON (intrinsics and extrinsics), "
                   "one camera or several")
    p.add_argument("--tags", default=str(DEFAULT_TAG_MAP), help="tag-to-object map JSON")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--expect", default=None, help="comma-separated objects that must be seen")
    g.add_argument("--session", default=None, help="a saved session whose objects must be seen")
    p.add_argument("--json", default=None, help="write the observation here")
    p.set_defaults(func=_perceive)
